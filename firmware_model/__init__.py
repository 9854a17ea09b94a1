"""The onboard software of one flight controller (pure, deterministic; docs/architecture.md)."""

from firmware_model import numba_cache as _numba_cache

_numba_cache.configure()
