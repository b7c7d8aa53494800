"""The plant bridge: a remote plant is the local plant, and failures are loud and quick."""

import dataclasses
import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest

from sim.plant import Plant, PlantConfig, bridge
from sim.plant.bridge import PlantBridgeError, PlantServer, RemotePlant, spawn_plant_server


def _volts(n_ticks, n_channels, seed=3):
    return np.random.default_rng(seed).uniform(-24.0, 24.0, size=(n_ticks, n_channels))


def _run(plant, volts):
    counts = np.array([plant.step(v) for v in volts])
    return counts, plant.true_counts.copy(), plant.time_s


@pytest.mark.parametrize("config", [
    PlantConfig(seed=7),
    PlantConfig(model="single", seed=11, moving_mass_kg=52.45e-3, impulse_noise_prob=0.01,
                impulse_noise_counts=300.0, initial_counts=20000.0),
], ids=["manipulator", "single"])
def test_remote_plant_reproduces_the_in_process_plant_exactly(config):
    volts = _volts(400, config.n_channels)
    local = Plant(config)
    local_counts, local_true, local_time = _run(local, volts)
    with spawn_plant_server(config) as remote:
        start = time.perf_counter()
        remote_counts, remote_true, remote_time = _run(remote, volts)
        per_step_us = 1e6 * (time.perf_counter() - start) / len(volts)
        # After a reset both start over: same noise sequence, same mechanics.
        assert np.array_equal(remote.reset(), local.reset())
        again, _, _ = _run(remote, volts[:50])
    print(f"\nremote step round trip: {per_step_us:.0f} us per tick")
    assert remote_counts.dtype == local_counts.dtype
    assert np.array_equal(remote_counts, local_counts)
    assert np.array_equal(remote_true, local_true)  # bit-exact floats over the socket
    assert remote_time == local_time
    assert np.array_equal(again, local_counts[:50])
    assert np.unique(local_counts[:, 0]).size > 100  # the sequence did move


def test_killed_server_fails_the_client_within_seconds():
    with spawn_plant_server(PlantConfig(model="single"), timeout_s=2.0) as remote:
        for _ in range(10):
            remote.step(1.0)
        remote.server_process.kill()
        remote.server_process.wait()
        # at once, not after the 2 s timeout: the error is the closed connection's (a wait
        # for the timeout would say "stopped answering"); no wall-clock bound to flake
        with pytest.raises(PlantBridgeError, match=r"closed the connection during STEP"):
            remote.step(1.0)
        with pytest.raises(PlantBridgeError, match=r"closed connection"):
            remote.step(1.0)


def test_hung_server_fails_the_client_after_its_timeout():
    with spawn_plant_server(PlantConfig(model="single"), timeout_s=1.0) as remote:
        remote.step(1.0)
        process = remote.server_process
        process.send_signal(signal.SIGSTOP)
        try:
            start = time.monotonic()
            with pytest.raises(PlantBridgeError, match=r"stopped answering: no reply to STEP "
                                                       r"within 1.0 s"):
                remote.step(1.0)
            waited_s = time.monotonic() - start
        finally:
            process.send_signal(signal.SIGCONT)
            process.kill()
    # it waited its timeout (a lower bound: load only lengthens a wait); the upper bound is
    # generous on purpose, 30 times the timeout: it only has to tell "the timeout applied"
    # from "waited without end", and a loaded 2-core machine delays a wake-up by seconds
    assert 0.9 < waited_s < 30.0


def _serve_in_thread(server):
    thread = threading.Thread(target=server.serve_one, daemon=True)
    thread.start()
    return thread


def test_version_mismatch_is_refused_by_the_server():
    server = PlantServer(idle_timeout_s=5.0, protocol_version=bridge.PROTOCOL_VERSION + 1)
    thread = _serve_in_thread(server)
    with pytest.raises(PlantBridgeError, match=(
            rf"protocol version mismatch: client speaks {bridge.PROTOCOL_VERSION}, "
            rf"server speaks {bridge.PROTOCOL_VERSION + 1}")):
        RemotePlant("127.0.0.1", server.port, PlantConfig(model="single"))
    thread.join(5.0)
    server.close()
    assert not thread.is_alive()


def test_version_mismatch_is_refused_by_the_client():
    # A peer that accepts any HELLO but answers with another version.
    listener = socket.create_server(("127.0.0.1", 0))

    def fake_server():
        conn, _ = listener.accept()
        with conn:
            bridge._recv(conn)
            bridge._send(conn, bridge.HELLO_OK, struct.pack("<HB", 99, 1))
            with pytest.raises(bridge._Closed):  # the client hangs up
                bridge._recv(conn)

    thread = threading.Thread(target=fake_server, daemon=True)
    thread.start()
    with pytest.raises(PlantBridgeError, match=r"client speaks 1, server at 127.0.0.1:\d+ "
                                               r"answered 99"):
        RemotePlant("127.0.0.1", listener.getsockname()[1], PlantConfig(model="single"))
    thread.join(5.0)
    listener.close()


def test_bad_configuration_is_reported_by_the_server():
    server = PlantServer(idle_timeout_s=5.0)
    thread = _serve_in_thread(server)
    config = PlantConfig(model="single")
    object.__setattr__(config, "tick_s", -1.0)  # bypass the client-side validation
    with pytest.raises(PlantBridgeError, match=r"bad plant configuration: tick_s = -1.0 is out "
                                               r"of range"):
        RemotePlant("127.0.0.1", server.port, config)
    thread.join(5.0)
    server.close()


def test_in_thread_server_serves_and_closes():
    server = PlantServer(idle_timeout_s=5.0)
    thread = _serve_in_thread(server)
    config = dataclasses.replace(PlantConfig(model="single"), seed=5)
    with RemotePlant("127.0.0.1", server.port, config) as remote:
        counts = [remote.step(2.0)[0] for _ in range(20)]
    thread.join(5.0)
    server.close()
    assert not thread.is_alive()  # CLOSE ended the session
    local = Plant(config)
    assert counts == [local.step(2.0)[0] for _ in range(20)]


def test_no_server_is_a_clear_error():
    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]
    with pytest.raises(PlantBridgeError, match=rf"cannot connect to the plant server at "
                                               rf"127.0.0.1:{port}"):
        RemotePlant("127.0.0.1", port, PlantConfig(model="single"), timeout_s=1.0)


def test_spawned_server_exits_with_its_client():
    with spawn_plant_server(PlantConfig(model="single")) as remote:
        process = remote.server_process
        remote.step(0.0)
    assert process.returncode == 0
