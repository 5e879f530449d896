"""Test helpers: the frames the table emulator receives and sends, and where the sensors are caught up."""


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


def record_sent(emulator) -> list[tuple[int, bytes, float | None]]:
    """Wrap ``emulator``'s send paths and return the list they fill with (id, data, time): a frame sent
    alone with the emulator's time, the frames of a run or block (a step's, stamped inside) with None."""
    sent = []
    bus = emulator.bus
    send, send_run, send_block = bus.send, bus.send_run, bus.send_block

    def record_send(msg, timeout=None):
        sent.append((msg.arbitration_id, bytes(msg.data), emulator.time_s))
        return send(msg, timeout)

    def record_run(run, timeout=None):
        sent.extend((run.arbitration_id, payload, None) for payload in run.payloads())
        return send_run(run, timeout)

    def record_block(block, timeout=None):
        sent.extend((frame_id, payload, None) for frame_id, payload in zip(block.ids.tolist(), block.payloads()))
        return send_block(block, timeout)

    bus.send, bus.send_run = record_send, record_run
    emulator._send_run, emulator._send_block = record_run, record_block
    return sent


def record_syncs(bench) -> list[float]:
    """Wrap ``bench.sync_sensors`` and return the list it fills with where the sensors were caught up
    (a batch's time, or the clock's time for the step after it)."""
    syncs, sync = [], bench.sync_sensors

    def record_sync(until_s=None):
        syncs.append(bench.clock.now() if until_s is None else until_s)
        return sync(until_s)

    bench.sync_sensors = record_sync
    return syncs
