"""dcwm: Discrete Codebook World Models (DCWM / DC-MPC) for simulated robot manipulation."""

__version__ = "0.1.0"
SCHEMA_VERSION = "1.0"
