"""``headmotion dashboard``: tune the loops, watch a live run and abort it, browse results.

A face like :mod:`headmotion.cli`, never a path to the stage around the supervisor: the
Monitor tab only subscribes to the run's telemetry and sends RETRACT, HOLD or a confirmed
re-arm on its command channel (:mod:`headmotion.runtime.telemetry`).
"""
