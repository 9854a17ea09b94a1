"""Emulated STM32H7 flight controllers: sans-IO MAVLink services and the per-FC endpoint.

See docs/fc_services.md. Every method takes the simulated time ``now_s`` explicitly.
"""
