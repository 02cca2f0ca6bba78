"""The plan over REST: the applied trajectory, the controller's gains, the obstacles, the
scenarios, the preview of a drawn path, the page's figures and the workspace.
"""

from __future__ import annotations

from fastapi import APIRouter

from core.scenario import list_scenarios
from server.edge import (
    C,
    Client,
    ServeSettings,
)
from server.messages import (
    CommandReply,
    TrajectoryBody,
)
from server.routes import reply
from server.rt.protocol import OP_STATES, JsonObject

__all__ = ["add_plan_routes"]


def add_plan_routes(api: APIRouter, settings: ServeSettings) -> None:
    """Register this area's routes on ``api`` (the guarded ``/api`` router)."""

    @api.get("/trajectory")
    def get_trajectory(console: C) -> JsonObject:
        return {
            "trajectory": console.plan["trajectory"],
            "insertion_mm": console.plan["insertion_mm"],
        }

    @api.get("/controller")
    def get_controller(console: C) -> JsonObject:
        return console.controller_settings()

    @api.get("/obstacles")
    def get_obstacles(console: C) -> JsonObject:
        """The plan's obstacles, and the compliant bodies a loaded scenario put in the
        simulated testbed's world (``environment``: planes and circles, core/contact.py)."""
        env = console.plan.get("environment", {}).get("environment", [])
        return {"obstacles": console.plan["obstacles"], "environment": env}

    @api.get("/scenarios")
    def scenarios() -> dict[str, list[str]]:
        return {"scenarios": list_scenarios()}

    @api.post("/scenarios/upload", response_model=CommandReply)
    def upload(body: JsonObject, console: C, client: Client) -> CommandReply:
        """A scenario file's content (JSON, the format of ``core/scenarios``), validated and
        checked for feasibility like a shipped one."""
        return reply(console, console.load_scenario_data(client, body))

    @api.get("/scenario")
    def current_scenario(console: C) -> JsonObject:
        """The plan as a scenario file (loads back through ``/scenarios/upload``)."""
        return console.scenario_data()

    @api.post("/trajectory/preview")
    def preview(body: TrajectoryBody, console: C) -> JsonObject:
        """The sampled path of a trajectory and whether it is feasible; applies nothing."""
        return console.preview_trajectory(body.model_dump())

    @api.get("/trajectory/check")
    def check_progress(console: C) -> JsonObject:
        """The testbed preview under way (Apply's, or Arm's after a change): the path's run
        time simulated so far and the whole (s), and since when; ``active`` false when none."""
        return console.check_progress()

    @api.get("/ui")
    def ui_settings() -> JsonObject:
        """What the page needs to know about this server: where the 3-D view is (``viser_path``
        on this port; null: no 3-D view), viser's own port (on loopback), and the states the
        loop takes each command in (``op_states``; a command not listed: every state)."""
        return {
            "viser_port": settings.viser_port,
            "viser_path": "/viser/" if settings.viser_port else None,
            "telemetry_hz": settings.telemetry_hz,
            "op_states": {op: list(states) for op, states in OP_STATES.items()},
        }

    @api.get("/workspace")
    def workspace(console: C) -> JsonObject:
        """Reachable tip points in x–z (mm) and the figures the drawing canvas needs."""
        return console.workspace()
