"""Tools around the robot: telemetry (Zenoh), the Rerun viewer, the operator CLI, benchmarks."""
