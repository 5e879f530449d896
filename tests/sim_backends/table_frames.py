"""Test helper: the frames the table emulator receives, each with the simulated time it handles it."""


def record_received(emulator) -> list[tuple[int, bytes, float]]:
    """Wrap ``emulator``'s receive paths and return the list they fill with (id, data, time): a frame the
    bus delivers at the emulator's time, a frame of the lockstep heartbeat task at its due time (the
    compiled step handles those, or ``_rx_one`` when the step goes the Python way: recorded once)."""
    received, scheduled = [], set()
    rx_one, take_scheduled = emulator._rx_one, emulator._take_scheduled

    def record_rx(msg):
        if id(msg) not in scheduled:  # a scheduled heartbeat is recorded as it is taken (below)
            received.append((msg.arbitration_id, bytes(msg.data), emulator.time_s))
        return rx_one(msg)

    def record_scheduled(until_s):
        due = take_scheduled(until_s)
        scheduled.clear()
        scheduled.update(id(msg) for _, msg in due)
        received.extend((msg.arbitration_id, bytes(msg.data), t) for t, msg in due)
        return due

    emulator._rx_one, emulator._take_scheduled = record_rx, record_scheduled
    return received
