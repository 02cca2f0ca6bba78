"""The viser 3-D view: measured (FBG) and model backbones, the FBG stations, the reference
trajectory and point, obstacles with transform gizmos, the critical point.

Nodes are created once and updated at most ``hz`` times a second from the newest telemetry, in
a thread of their own. A gizmo move goes through :meth:`Console.move_obstacle` (validated and
recorded like an API call), on behalf of the client holding control; with nobody holding it
the move is refused and the gizmo snaps back. viser works in metres: positions are mm / 1000.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from server.console import Console, Forbidden, Refused
from server.plan_tables import ObstacleTable
from server.rt.protocol import JsonObject, LoopState, Snapshot
from server.sessions import FORCE_MM_PER_N, force_arrow

__all__ = ["Scene3D"]

log = logging.getLogger(__name__)
M = 1e-3  # mm → m


def _xz3(points_xz: Any) -> np.ndarray:
    p = np.asarray(points_xz, dtype=float)
    return np.stack([p[:, 0] * M, np.zeros(len(p)), p[:, 1] * M], axis=1)


def _strip(points: np.ndarray) -> np.ndarray:
    """(N, 3) polyline → (N − 1, 2, 3) segments."""
    return np.stack([points[:-1], points[1:]], axis=1)


class Scene3D:
    def __init__(
        self,
        console: Console,
        host: str,
        port: int,
        hz: float = 15.0,
        edits: bool = False,
        bridged: Callable[[], int] | None = None,
        page_at: Callable[[int], str | None] | None = None,
    ) -> None:
        import viser

        self.console = console
        #: obstacle gizmos that move obstacles, acting as the controlling client (off by
        #: default: viser's port knows no identity)
        self.edits = edits
        #: viser clients that came through the API's bridge (:mod:`server.viser_proxy`): a
        #: gizmo edit is honoured only while no other client is connected
        self.bridged = bridged
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        # no shadows, no environment map: lines and spheres need neither, and without a GPU
        # (software WebGL) they made every frame of the view cost the page its frame rate
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.configure_environment_map(hdri=None)
        # viser's own panel (connection, scene tree) docked right and minimized: in the
        # console's embedded view it covered half the scene; the operator can open it
        self.server.gui.main_panel.dock_right()  # viser 1.1: replaces control_layout=…
        self.server.gui.main_panel.minimize()
        self.server.gui.configure_theme(
            control_width="small",
            dark_mode=True,
            show_logo=False,
            show_share_button=False,
        )
        cam = self.server.initial_camera  # looking at the bending plane (x–z) from −y
        cam.position = (0.0, -0.3, 0.11)
        cam.look_at = (0.0, 0.0, 0.1)
        cam.up = (0.0, 0.0, 1.0)
        s = self.server.scene
        s.add_grid(
            "/grid",
            width=0.3,
            height=0.3,
            cell_size=0.01,
            section_size=0.05,
            cell_color=(55, 62, 72),
            section_color=(95, 110, 130),
            plane_color=(20, 24, 30),
            shadow_opacity=0.0,
            plane="xz",
            position=(0, 0.004, 0.12),  # just behind the bending plane (no z-fighting)
        )
        # every live node under one frame: a page that replays shadows it (hidden) for its own
        # viser client, and sees its replay's nodes instead (_ClientReplay); the others stay live
        self.live = s.add_frame("/live", show_axes=False)
        straight = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.16]])
        self.measured = s.add_line_segments(
            "/live/measured", _strip(straight), (30, 140, 255), thickness=0.0025
        )
        self.model = s.add_line_segments(
            "/live/model", _strip(straight), (255, 150, 30), thickness=0.0015
        )
        self.path = s.add_line_segments(
            "/live/trajectory",
            _strip(straight) * 0,
            (120, 120, 120),
            thickness=0.0004,
            visible=False,
        )
        self.ref = s.add_icosphere("/live/reference", radius=0.0015, color=(40, 220, 40))
        self.critical = s.add_icosphere(
            "/live/critical", radius=0.0012, color=(255, 40, 40), visible=False
        )
        self.d0 = s.add_line_segments(
            "/live/d0", np.zeros((1, 2, 3)), (255, 40, 40), thickness=0.0005, visible=False
        )
        # the proximity cue: a halo at the critical point once d < ε (yellow), a bigger red
        # one in collision (d < 0), and the distance beside it
        self.near = s.add_icosphere(
            "/live/proximity/near", radius=0.004, color=(242, 201, 76), opacity=0.35, visible=False
        )
        self.hit = s.add_icosphere(
            "/live/proximity/collision",
            radius=0.006,
            color=(255, 40, 40),
            opacity=0.4,
            visible=False,
        )
        self.near_label = s.add_label("/live/proximity/label", "", position=(0.0, 0.0, 0.0))
        self.force = s.add_arrows(
            "/live/tip_force",
            np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.001]]], dtype=np.float32),
            (250, 220, 40),
            shaft_radius=0.0006,
            head_radius=0.0015,
            head_length=0.003,
            visible=False,
        )
        self.force_sigma = s.add_line_segments(
            "/live/tip_force/2sigma",
            np.zeros((1, 2, 3)),
            (250, 220, 40),
            thickness=0.0005,
            visible=False,
        )
        self.force_label = s.add_label("/live/tip_force/label", "", position=(0.0, 0.0, 0.0))
        self.env = s.add_line_segments(
            "/live/environment",
            np.zeros((1, 2, 3)),
            (143, 209, 158),
            thickness=0.0008,
            visible=False,
        )
        self._env_drawn: Any = None
        stations = [st for st in console.manip.fbg.stations_mm]
        self.stations = [
            s.add_icosphere(f"/live/fbg/{i}", radius=0.001, color=(255, 255, 255))
            for i in range(len(stations))
        ]
        self.obstacles: dict[str, tuple[Any, ...]] = {}
        self._drawn: dict[str, float] = {}  # each obstacle's radius as drawn
        #: the pages that replay: their viser clients' own replay views, by viser client id
        self.replays: dict[int, _ClientReplay] = {}
        #: the page (console client id) a bridged viser client came from, by the local port
        #: of the bridge's socket to viser (server.viser_proxy.ViserBridge.page_at)
        self.page_at = page_at
        self.hz = hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viser-scene", daemon=True)
        self._thread.start()

    def _sync_obstacles(self, plan: Mapping[str, ObstacleTable], t_s: float) -> None:
        """The obstacles of ``plan`` where they are at run time ``t_s`` (centre + v·t, as the
        loop moves them), with their gizmos when edits are on."""
        s = self.server.scene
        for oid in list(self.obstacles):
            ob = plan.get(oid)
            if ob is None or self._drawn[oid] != ob["radius_mm"]:
                for h in self.obstacles.pop(oid):
                    h.remove()
        for oid, ob in plan.items():
            pos = _obstacle_at(ob, t_s)
            if oid not in self.obstacles:
                self._drawn[oid] = ob["radius_mm"]
                sphere = s.add_icosphere(
                    f"/live/obstacles/{oid}",
                    radius=ob["radius_mm"] * M,
                    color=(220, 60, 60),
                    opacity=0.45,
                )
                handles: tuple[Any, ...] = (sphere,)
                if self.edits:
                    gizmo = s.add_transform_controls(
                        f"/live/gizmos/{oid}",
                        scale=0.03,
                        active_axes=(True, False, True),
                        disable_rotations=True,
                        position=pos,
                    )
                    self._bind(oid, gizmo)
                    handles = (sphere, gizmo)
                self.obstacles[oid] = handles
            self.obstacles[oid][0].position = pos
            if len(self.obstacles[oid]) > 1 and t_s == 0.0:
                self.obstacles[oid][1].position = pos  # the gizmo edits the plan's centre

    def _bind(self, oid: str, gizmo: Any) -> None:
        @gizmo.on_update  # type: ignore[untyped-decorator]
        def _moved(event: Any) -> None:
            if getattr(event, "phase", "end") != "end":
                return
            ob = self.console.plan["obstacles"].get(oid)
            if ob is None:
                return
            x, _, z = (float(v) / M for v in gizmo.position)
            try:
                self._edit_allowed(getattr(event, "client_id", None))
                self.console.move_obstacle(
                    self.console.lease.holder(), oid, {**ob, "center_mm": [x, z]}
                )
            except (Refused, Forbidden) as e:
                log.info("gizmo move of %s refused: %s", oid, e)
                gizmo.position = (ob["center_mm"][0] * M, 0.0, ob["center_mm"][1] * M)

    def _edit_allowed(self, client_id: int | None) -> None:
        """A gizmo edit from viser client ``client_id`` (None: made by the server itself) is
        honoured only from a client viser knows (it sent its camera), and only while every
        client viser knows came through the API's bridge: a page on viser's loopback port
        directly (a hostile page can reach it) turns edits off while it is there."""
        if client_id is None or self.bridged is None:
            return
        clients = self.server.get_clients()
        if client_id not in clients:
            raise Forbidden("a gizmo edit from a viser client that never showed the scene")
        if len(clients) > self.bridged():
            raise Forbidden(
                "a 3-D view client is connected to viser's port directly (not through the "
                "console's /viser/): gizmo edits are off while it is there"
            )

    def _run(self) -> None:
        last_traj = None
        while not self._stop.wait(1.0 / self.hz):
            try:
                last_traj = self._live(last_traj)
                self._replays()
            except Exception:  # the view must never take the server down
                log.exception("viser scene update failed")

    def _live(self, last_traj: Any) -> Any:
        """The shared scene: the live backbones, obstacles, cues (every page that does not
        replay sees it)."""
        live = self.console.latest
        # idle: the plan's positions (a reset puts them back)
        t = live["t_run_s"] if live and live["state"] != LoopState.IDLE else 0.0
        self._sync_obstacles(self.console.plan["obstacles"], t)
        self._environment(self.console.plan.get("environment", {}))
        traj = self.console.plan["trajectory"]
        if traj is not None and traj is not last_traj and len(traj["waypoints_mm"]) >= 2:
            self.path.points = _strip(_xz3(traj["waypoints_mm"]))
            self.path.visible = True
            last_traj = traj
        snap = live
        if snap is None:
            return last_traj
        if snap.get("measured_xz"):
            pts = _xz3(snap["measured_xz"])
            self.measured.points = _strip(pts)
            L = self.console.manip.segment_ends_mm[-1]
            for h, st in zip(self.stations, self.console.manip.fbg.stations_mm, strict=True):
                k = round(st / L * (len(pts) - 1))
                h.position = tuple(pts[min(k, len(pts) - 1)])
        # the model backbone while a controller runs (bends given); none before the run
        # (armed: the ramp), so a stale one is not left standing
        self.model.visible = snap.get("bend_deg") is not None
        if snap.get("model_xz"):
            self.model.points = _strip(_xz3(snap["model_xz"]))
        if snap.get("reference_mm"):
            r = snap["reference_mm"]
            self.ref.position = (r[0] * M, 0.0, r[1] * M)
        self._critical(snap)
        self._tip_force(snap)
        return last_traj

    def page_of(self, client_id: int) -> str | None:
        """The console page a viser client came from (through the bridge), or None: the
        bridge's socket to viser is the client's remote end (its local port names the page).
        Reads viser's connection table (``_websock_server._live_connections``, viser 1.x: a
        private name, checked by tests/test_viser_bridge.py)."""
        if self.page_at is None:
            return None
        try:
            conn = self.server._websock_server._live_connections.get(client_id)
            port = int(conn.remote_address[1]) if conn is not None else None
        except (AttributeError, TypeError, IndexError, ValueError):
            return None
        return self.page_at(port) if port is not None else None

    def _replays(self) -> None:
        """Each page that replays sees its replay in its own viser client (the live nodes
        shadowed there); a page that stops (or whose replay goes stale) sees live again."""
        clients = self.server.get_clients()
        for cid in list(self.replays):
            if cid not in clients:
                self.replays.pop(cid)  # its handles went with its connection
        for cid, client in clients.items():
            page = self.page_of(cid)
            frame = self.console.shown_replay_frame(page) if page is not None else None
            view = self.replays.get(cid)
            if frame is None:
                if view is not None:
                    self.replays.pop(cid).close()
                continue
            if view is None:
                view = self.replays[cid] = _ClientReplay(client)
            view.show(frame)

    def _critical(self, snap: Snapshot) -> None:
        """The critical point and d₀ (eq. 41): from the nearest obstacle surface to it."""
        cp, d0 = snap.get("critical_mm"), snap.get("d0_mm")
        d = snap.get("obstacle_distance_mm")
        eps = self.console.manip.control.avoidance_distance_mm
        if cp is None or d0 is None:
            self.critical.visible = self.d0.visible = False
            self.near.visible = self.hit.visible = False
            self.near_label.text = ""
            return
        p = np.array([cp[0], 0.0, cp[1]]) * M
        q = p - np.array([d0[0], 0.0, d0[1]]) * M
        self.critical.position = tuple(p)
        self.d0.points = np.stack([q, p])[None].astype(np.float32)
        self.critical.visible = self.d0.visible = True
        dist = float(d) if d is not None else math.inf
        close = dist < eps
        self.near.visible = close and dist >= 0.0
        self.hit.visible = dist < 0.0
        self.near.position = self.hit.position = tuple(p)
        self.near_label.position = tuple(p + np.array([0.0, 0.0, 0.008]))
        self.near_label.text = (
            (f"COLLISION {-dist:.1f} mm deep" if dist < 0.0 else f"d {dist:.1f} mm < ε {eps:g}")
            if close
            else ""
        )

    def _environment(self, env: JsonObject) -> None:
        """A loaded scenario's compliant bodies (a spring's face, a disc) as green outlines
        (``env``: ``core.contact.ExternalLoads.to_dict``'s tables)."""
        bodies = env.get("environment")
        if not isinstance(bodies, list):
            bodies = []
        if bodies is self._env_drawn:
            return
        self._env_drawn = bodies
        segs = []
        for b in bodies:
            if b["shape"] == "circle":
                c, r = np.asarray(b["center_mm"], float), float(b["radius_mm"])
                a = np.linspace(0.0, 2 * np.pi, 49)
                ring = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
                segs.append(_strip(_xz3(ring)))
            else:
                p, n = np.asarray(b["point_mm"], float), np.asarray(b["normal"], float)
                w = float(b.get("half_width_mm") or 0.0) or 100.0
                along = np.array([n[1], -n[0]])
                face = np.stack([p + w * along, p - w * along])
                back = face - 6.0 * n
                segs.append(_strip(_xz3(np.concatenate([face, back[::-1], face[:1]]))))
        self.env.points = (
            np.concatenate(segs).astype(np.float32) if segs else np.zeros((1, 2, 3), np.float32)
        )
        self.env.visible = bool(segs)

    def _tip_force(self, snap: Snapshot) -> None:
        """The tip-force estimate (core/force.py) as an arrow ending at its load's point (the
        tip, or where on the shaft it was located; :func:`server.sessions.force_arrow`, as the
        recording's), ``FORCE_MM_PER_N`` long per N, with its
        2σ ellipse around the arrow's tail (where the arrow may start, given the estimate's
        covariance); red with its magnitude beside it while the contact alarm is up."""
        arrow, cov = force_arrow(snap), snap.get("tip_force_cov_N2")
        if arrow is None or cov is None:
            self.force.visible = self.force_sigma.visible = False
            self.force_label.text = ""
            return
        tail, at, contact = np.asarray(arrow[0]), np.asarray(arrow[1]), arrow[2]
        self.force.points = _xz3(np.stack([tail, at]))[None].astype(np.float32)
        c = np.array([[cov[0], cov[1]], [cov[1], cov[2]]])
        vals, vecs = np.linalg.eigh(c)
        ang = np.linspace(0.0, 2 * np.pi, 33)
        circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        ring = tail + (circle * 2.0 * np.sqrt(np.maximum(vals, 0.0))) @ vecs.T * FORCE_MM_PER_N
        self.force_sigma.points = _strip(_xz3(ring))
        colour = (255, 60, 60) if contact else (250, 220, 40)
        self.force.colors = np.array(colour, dtype=np.uint8)
        self.force.visible = self.force_sigma.visible = True
        self.force_label.position = tuple(_xz3([tail])[0])
        F = np.asarray(snap["tip_force_N"], dtype=float)
        self.force_label.text = f"{float(np.hypot(*F)):.2f} N" if contact else ""

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()


def _obstacle_at(ob: ObstacleTable, t_s: float) -> tuple[float, float, float]:
    """An obstacle's centre at run time ``t_s`` (centre + v·t, as the loop moves it), m."""
    v = ob.get("velocity_mm_per_s") or (0.0, 0.0)
    x, z = (ob["center_mm"][k] + v[k] * t_s for k in (0, 1))
    return (x * M, 0.0, z * M)


class _ClientReplay:
    """One page's replay in its own viser client: the shared live frame shadowed (hidden) for
    that client, and the replayed frame's backbones, reference, critical point and its
    session's own obstacles (where they were at the frame's run time), with a label."""

    def __init__(self, client: Any) -> None:
        s = client.scene
        self.shadow = s.add_frame("/live", show_axes=False, visible=False)
        self.root = s.add_frame("/replay", show_axes=False)
        flat = np.zeros((1, 2, 3), np.float32)
        self.measured = s.add_line_segments(
            "/replay/measured", flat, (30, 140, 255), thickness=0.0025
        )
        self.model = s.add_line_segments("/replay/model", flat, (255, 150, 30), thickness=0.0015)
        self.ref = s.add_icosphere("/replay/reference", radius=0.0015, color=(40, 220, 40))
        self.critical = s.add_icosphere(
            "/replay/critical", radius=0.0012, color=(255, 40, 40), visible=False
        )
        self.label = s.add_label("/replay/label", "", position=(0.0, 0.0, 0.2))
        self.client = client
        self.obstacles: dict[str, tuple[Any, float]] = {}

    def show(self, shown: Any) -> None:
        snap, t_run = shown["frame"], shown["frame"].get("t_run_s") or 0.0
        self.label.text = f"REPLAY t = {shown['session_t_s']:.2f} s (run t {t_run:.2f} s)"
        if snap.get("measured_xz"):
            self.measured.points = _strip(_xz3(snap["measured_xz"]))
        self.model.visible = bool(snap.get("model_xz"))
        if snap.get("model_xz"):
            self.model.points = _strip(_xz3(snap["model_xz"]))
        if snap.get("reference_mm"):
            r = snap["reference_mm"]
            self.ref.position = (r[0] * M, 0.0, r[1] * M)
        cp = snap.get("critical_mm")
        self.critical.visible = cp is not None
        if cp is not None:
            self.critical.position = (cp[0] * M, 0.0, cp[1] * M)
        plan = shown["obstacles"]
        for oid in list(self.obstacles):
            if oid not in plan or self.obstacles[oid][1] != plan[oid]["radius_mm"]:
                self.obstacles.pop(oid)[0].remove()
        for oid, ob in plan.items():
            if oid not in self.obstacles:
                h = self.client.scene.add_icosphere(
                    f"/replay/obstacles/{oid}",
                    radius=ob["radius_mm"] * M,
                    color=(220, 60, 60),
                    opacity=0.45,
                )
                self.obstacles[oid] = (h, ob["radius_mm"])
            self.obstacles[oid][0].position = _obstacle_at(ob, t_run)

    def close(self) -> None:
        """Back to live: the replay's nodes and the shadow go (the shared frame shows again)."""
        self.root.remove()
        self.shadow.remove()
