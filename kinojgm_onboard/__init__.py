"""KinoJGM onboard autonomy: Kino-JSS planning and GP-MPC tracking over MAVLink."""

__version__ = "0.1.0"
