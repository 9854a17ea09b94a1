"""The networked SITL: the loop, its clock, UDP edges, control channel, fleet and workers."""
