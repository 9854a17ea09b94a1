"""The motion-capture emulation: the Vicon model and its UDP Object Stream sender."""
