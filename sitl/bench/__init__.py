"""The benches: ``bench_all`` (every benchmark, one report), ``bench_robust`` (the
robustness matrix), ``bench_latency`` and ``bench_lockstep`` (latency, lockstep overhead),
``baseline_controller`` (the numpy/pymavlink baseline they compare against) and ``common``
(what they share). Run them as scripts: ``python3 sitl/bench/bench_all.py --help``."""
