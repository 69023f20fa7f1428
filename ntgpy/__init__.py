"""ntgpy: NTG-style optimal control and distributed receding horizon control."""

__version__ = "0.1.0"
