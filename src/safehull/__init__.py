"""safehull: safety-critical containment control for quadrotor teams."""
__version__ = "0.1.0"
