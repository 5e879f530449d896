"""The bench itself: the devices behind their drivers and the nav loop they feed, virtual (lockstep
world) or hardware (real time), the clocks, the host's real-time settings, the device configuration
and the virtual devices' fault-spec language."""
