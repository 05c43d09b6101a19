"""Shared helpers of the fxtrack bench and test tools (``bench_latency.py``,
``baseline_controller.py``, ``hostile.py``): raw MAVLink framing, the baseline control law,
the hostile frame generator and a minimal echo controller."""
