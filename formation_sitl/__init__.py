"""formation-sitl's library entry points for other projects.

``formation_sitl.testing``: the SITL as a pytest fixture and a context manager, for MAVLink
integration tests of ground stations, MAVSDK apps and companion-computer services
(docs/testing_with_formation_sitl.md).
"""
