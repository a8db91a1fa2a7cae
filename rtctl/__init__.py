"""rtctl: real-time controller for the hydraulic servo of a USV water-jet nozzle."""

__version__ = "0.1.0"
