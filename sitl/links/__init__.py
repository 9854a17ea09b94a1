"""The Wi-Fi links: the ESP32 bridge link model and the medium that routes through it."""
