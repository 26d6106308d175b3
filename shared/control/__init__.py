"""The behavior-based controller of §IV (Fig. 3), as small pure modules testable without the bus.

* :mod:`.profiles`    — bell-shaped (minimum-jerk) timing used by every generated movement;
* :mod:`.posture`     — the guard posture file and the *defensive posture* module;
* :mod:`.ik`          — damped least-squares IK against the robot's site Jacobians;
* :mod:`.primitive_module` — one module per primitive file: request → plan (interpolation,
  IK over the exemplar space, Jacobian refinement) → :class:`~.playback.Movement`;
* :mod:`.playback`    — open-loop playback of a movement on the simulator clock;
* :mod:`.arbitration` — the *motor controller*: priority arbitration per DOF;
* :mod:`.director`    — the *director*: request queue, selection and activation;
* :mod:`.controller`  — the composition the service wires to Zenoh.
"""
