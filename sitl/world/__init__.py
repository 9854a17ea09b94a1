"""The world around the flight controllers: bodies, wind, sensors, the navigation chain."""
