"""Shared helpers of the fxtrack bench and test tools (``bench/bench_latency.py``,
``bench/baseline_controller.py``, ``clients/hostile.py``): raw MAVLink framing, the baseline control law,
the hostile frame generator and a minimal echo controller."""
