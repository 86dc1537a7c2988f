"""The plant's radio socket loses nothing on a lossless link, and counts what the kernel drops.

The unpaced burst runs the real chain (``gcs.bench_link``'s emulator mode: the plant with its
link emulator on ``interactive`` kept stepping by a minimal lockstep client, the bridge as a
process, a UDP ground station in its own process) and asserts on what reached the station.
"""

from __future__ import annotations

import socket

from protocols.link import open_link
from protocols.mavlink import new_mav
from sitl.link_emulator import LinkParams
from sitl.radio import RadioBridge


def test_an_unpaced_burst_of_50000_frames_on_interactive_arrives_complete():
    from gcs.bench_link import measure

    report = measure(frames=50_000, rate_hz=None, mode="emulator", warmup=100)
    # the station received every measured frame, byte-identical to what was sent (tagged by index)
    assert report["frames_received"] == report["frames_sent"] == 50_000 and report["complete"]
    assert report["receiver"]["socket_drops"] == 0 and "foreign" not in report["receiver"]
    plant = report["plant"]
    assert plant["radio_rx_socket_drops"] == 0 and plant["radio_rx_bad"] == 0
    assert plant["radio_rx_frames"] == plant["emulator_down"]["delivered_frames"] == plant["down_published"] >= 50_000
    # the bridge had every frame the plant published, but for warm-up frames published before its
    # subscription matched (the path is up once one reaches the station: under load, 1 of 100)
    early = report["warmup_until_path_up"] - 1
    assert plant["down_published"] - early <= report["bridge_stats"]["down_frames"] <= plant["down_published"]


def test_what_the_kernel_drops_at_the_radio_socket_is_counted():
    """A receive buffer far too small for a burst sent between two polls: the frames the kernel
    drops are in the plant's link statistics, and with those read they add up to what was sent."""
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51,
                     udp_rcvbuf_bytes=4096)
    bridge = RadioBridge(LinkParams.defaults("interactive"), link, seed=0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.connect(("127.0.0.1", link.local_port))
        mav = new_mav(1, 1)
        sent = 2000
        for i in range(sent):
            tx.send(mav.attitude_encode(i, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(mav))
        bridge.poll(4000)
        io = bridge.snapshot(4000)["io"]
        assert io["radio_rx_buffer_bytes"] < 100_000
        assert io["radio_rx_socket_drops"] > 0
        assert io["radio_rx_frames"] + io["radio_rx_socket_drops"] == sent
        assert bridge.emulator.down.stats.offered_frames == io["radio_rx_frames"]
    finally:
        tx.close()
        bridge.close()
        link.close()
