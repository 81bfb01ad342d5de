"""The simulated boom: MuJoCo model from the boom YAML, environments, and (later) CAN nodes."""
