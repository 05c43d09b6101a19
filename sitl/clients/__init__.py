"""MAVLink clients run against fxtrack: ``gcs_client`` (a scripted ground station: parameters,
commands, telemetry), ``hardening_param_client`` (a parameter-protocol client for the
hardening tests) and ``hostile`` (a generator of hostile MAVLink traffic). Run them as
scripts: ``python3 sitl/clients/gcs_client.py --help``."""
