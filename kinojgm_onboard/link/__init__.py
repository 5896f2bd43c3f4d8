"""Link: MAVLink to and from the flight controller (sans-IO codec; transports to come)."""
