// @ts-check
// Generated from server/rt/protocol.py (Snapshot) and server/ws_messages.py by
// `python -m server.typedefs`: do not edit. tests/test_typedefs.py fails when this
// file and the models disagree.

/**
 * Why the loop stopped motion (the stop event's ``cause``).
 * @typedef {"operator" | "tracking_error" | "tension" | "bend_range" | "insertion_range" | "contact" | "tip_force" | "heartbeat" | "stale_fbg" | "device" | "internal" | "loop_exit"} InterlockCause
 */

/**
 * The loop's lifecycle (as ros2_control's): see :data:`TRANSITIONS`.
 * @typedef {"idle" | "armed" | "running" | "done" | "stopped" | "fault"} LoopState
 */

/**
 * A tick's execution time per phase (read, sense, control, write), ms.
 * @typedef {object} PhaseTimes
 * @property {number} read
 * @property {number} sense
 * @property {number} control
 * @property {number} write
 */

/**
 * What the receivers dropped as not to be trusted, since the devices opened (once a second in the telemetry; ``GET /api/stats``).
 * @typedef {object} TrustCounters
 * @property {number} fbg_foreign FBG datagrams from another sender than the set one
 * @property {number} fbg_implausible samples with a grating outside its window (that station dropped)
 * @property {number} fbg_unused of them, samples not used (no station left, or a bad temperature grating)
 * @property {number} fbg_resyncs sequence jumps taken up after consistent samples
 * @property {number} fbg_malformed datagrams that did not parse
 * @property {number} fbg_peaks_missing gratings with no interrogator peak in their window (a dropout)
 * @property {number} fbg_peaks_extra interrogator peaks in no grating's window
 * @property {number} fbg_peaks_ambiguous gratings with two or more peaks in their window (dropped)
 * @property {number} fbg_reconnects the interrogator's stream opened again after a drop
 * @property {number} can_foreign CAN frames from another sender than the bus peer
 */

/**
 * The loop's snapshot of one tick (channel ``/loop/tick``; WebSocket ``telemetry``).
 * @typedef {object} Telemetry
 * @property {number} tick
 * @property {number} stamp_ns
 * @property {LoopState} state
 * @property {string} reason
 * @property {"ol" | "cl" | "cl-noa"} mode
 * @property {number} t_run_s
 * @property {number} period_ms
 * @property {PhaseTimes} exec_ms
 * @property {number} overruns
 * @property {number} fbg_age_ms
 * @property {number[]} pull_in_mm
 * @property {number} insertion_mm
 * @property {number[]} feedback_mm
 * @property {number[]} tension_feedback_N
 * @property {number[][]} [measured_xz]
 * @property {number[][]} [model_xz]
 * @property {number[]} [bend_deg]
 * @property {number[]} [bend_measured_deg] the bends read off the FBG backbone (closed loop), deg
 * @property {number} [duration_s] the run's whole duration (path + dwells)
 * @property {number} [ramp_mm_to_go] armed, before the run: the set-points' largest distance to the start pose
 * @property {boolean} [paused] armed after a pause (the run resumes at t_run_s)
 * @property {"ramp" | "ready" | "paused" | "dwell" | "path" | "done" | "straighten" | "relax" | "jog"} [phase] armed: ramping to the start pose, at it, or paused; running: in a dwell or on the path; done
 * @property {number[]} [reference_mm]
 * @property {number[]} [tip_mm]
 * @property {number[]} [error_mm]
 * @property {number[]} [tension_N]
 * @property {boolean} [avoidance]
 * @property {number} [obstacle_distance_mm]
 * @property {number} [fbg_stamp_ns]
 * @property {number} [busy_ms]
 * @property {number} [axial_force_N] the paper's E·A·ε₀ at the distal station, uncorrected, N
 * @property {number[]} [tip_force_N] the tip-force estimate (core/force.py, Kalman-filtered): (f_x, f_z), base frame, N
 * @property {number[]} [tip_force_cov_N2] its covariance (xx, xz, zz), N², the bias part included
 * @property {number} [tip_force_axial_N] its compressive component along the tip's tangent, N
 * @property {number} [tip_force_axial_sigma_N]
 * @property {number} [tip_force_lateral_N] its component along the tip's in-plane normal (toward +x), N
 * @property {number} [tip_force_lateral_sigma_N]
 * @property {number} [tendon_compression_N] the tendons' compression at the distal station, taken out, N
 * @property {boolean} [contact] the estimate says the manipulator touches
 * @property {number} [contact_s_mm] arc length of the estimated load's point (the tip, or a side)
 * @property {InterlockCause} [cause] stopped or fault: why the loop stopped motion, for software (reason: for people)
 * @property {number[]} [strain_ue]
 * @property {number[]} [wavelengths_nm] this sample's, per grating; null: held back
 * @property {number[]} [critical_mm]
 * @property {number[]} [d0_mm]
 * @property {TrustCounters} [trust]
 * @property {number} [decimation] above 100 Hz the whole snapshot is sent (and recorded on /loop/tick) every N-th tick and at every change of state; every tick is on /loop/stats
 */

/** The fields of a Telemetry message, in the model's order. */
export const TELEMETRY_FIELDS = Object.freeze(["tick", "stamp_ns", "state", "reason", "mode", "t_run_s", "period_ms", "exec_ms", "overruns", "fbg_age_ms", "pull_in_mm", "insertion_mm", "feedback_mm", "tension_feedback_N", "measured_xz", "model_xz", "bend_deg", "bend_measured_deg", "duration_s", "ramp_mm_to_go", "paused", "phase", "reference_mm", "tip_mm", "error_mm", "tension_N", "avoidance", "obstacle_distance_mm", "fbg_stamp_ns", "busy_ms", "axial_force_N", "tip_force_N", "tip_force_cov_N2", "tip_force_axial_N", "tip_force_axial_sigma_N", "tip_force_lateral_N", "tip_force_lateral_sigma_N", "tendon_compression_N", "contact", "contact_s_mm", "cause", "strain_ue", "wavelengths_nm", "critical_mm", "d0_mm", "trust", "decimation"]);

/**
 * An event as the loop sends it (and ``server.messages.EventMessage`` records it).
 * @typedef {object} LoopEvent
 * @property {string} kind
 * @property {string} message
 * @property {string} severity
 * @property {number} stamp_ns
 * @property {string} [cause]
 * @property {string} [utc]
 * @property {string} [operator]
 */

/**
 * The socket opened: this page's identity (send ``secret`` with every command).
 * @typedef {object} WsHello
 * @property {"hello"} type
 * @property {string} client_id
 * @property {string} secret
 * @property {string} controller
 */

/**
 * A ``resume`` took: the page is its old client again (control kept if it held it).
 * @typedef {object} WsResumed
 * @property {"resumed"} type
 * @property {string} client_id
 * @property {string} secret
 * @property {string} controller
 */

/**
 * The newest snapshot (``Telemetry``), with who holds control and what is taken now.
 * @typedef {object} WsTelemetryOwn
 * @property {"telemetry"} type
 * @property {string} controller
 * @property {string} controller_name
 * @property {string[]} allowed_ops
 */

/**
 * The newest snapshot (``Telemetry``), with who holds control and what is taken now.
 * @typedef {Telemetry & WsTelemetryOwn} WsTelemetry
 */

/**
 * An event as the log keeps it (``GET /api/events``).
 * @typedef {object} WsEventOwn
 * @property {"event"} type
 */

/**
 * An event as the log keeps it (``GET /api/events``).
 * @typedef {LoopEvent & WsEventOwn} WsEvent
 */

/**
 * A command's (``data``) or a control request's (``controller``) answer to ``id``.
 * @typedef {object} WsReply
 * @property {"reply"} type
 * @property {*} id
 * @property {boolean} ok
 * @property {string} [controller]
 * @property {Object<string, *>} [data]
 */

/**
 * A message refused: 403 not allowed, 409 refused by the loop or the console (``refusal``: its code; ``kind``: a plan failure's or a bad field's), 422 malformed.
 * @typedef {object} WsError
 * @property {"error"} type
 * @property {number} code
 * @property {string} error
 * @property {string} request
 * @property {string} [refusal]
 * @property {string} [kind]
 */

/**
 * Every message the WebSocket /ws sends, told apart by its `type`.
 * @typedef {WsHello | WsResumed | WsTelemetry | WsEvent | WsReply | WsError} ServerMessage
 */

/** The `type` of every message the WebSocket sends. */
export const SERVER_MESSAGE_TYPES = Object.freeze(["hello", "resumed", "telemetry", "event", "reply", "error"]);
