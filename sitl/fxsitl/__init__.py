"""fxsitl: the SITL vehicle stub of fxtrack, a PX4 or ArduPilot quadrotor over MAVLink.

# Layout
- ``cli``        command line -> ``vehicle.Config``; ready/summary lines; exit codes.
- ``vehicle``    the main loop: lockstep or free running, routing, telemetry, faults.
- ``link``       pymavlink connections with drop/latency/jitter injection (the only IO).
- ``autopilot``  sans-IO core shared by both autopilots: setpoint decoding, arming, modes.
- ``px4``        PX4 modes, OFFBOARD rules, offboard-loss failsafe, parameters.
- ``ardupilot``  ArduCopter modes, GUIDED rules, GUID_TIMEOUT, parameters.
- ``poscontrol`` PX4-style position/velocity P-PID cascade (pure).
- ``attitude``   PX4-like attitude P and rate PID loops for the rigid body (pure).
- ``dynamics``   point-mass (paper eq. 47-49) and SIH-like rigid-body models (pure).
- ``params``     parameter table and its MAVLink encodings (pure).
- ``truth``      truth CSV and events JSON Lines writers.
"""

__version__ = "0.1.0"
