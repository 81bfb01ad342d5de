"""boomd: aims a rock-drilling jumbo's boom at each hole of a drill plan."""

__version__ = "0.1.0"
