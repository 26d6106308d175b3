"""Evaluation: labelled datasets, metrics, a DTW baseline and the report of ``ares eval`` (issue 16).

| module | job |
|---|---|
| ``labels`` | per-frame ground truth from the controller's events or from segments |
| ``cache`` | the content-keyed dataset cache under ``.cache/eval/`` |
| ``ares_dataset`` | the ``ares`` set: the robot over the real bus, simulator in lockstep |
| ``datasets`` | ``load_dataset(name)``: ares, animations, mocap, human_strikes, user sets |
| ``metrics`` | per-frame accuracy, per-classifier rates, confusion, decision latency, clips with FPs |
| ``progress`` | progress bars (rich) for the long steps |

See ``docs/evaluation.md``.
"""
