"""The live Foxglove view (``--foxglove [HOST:]PORT``, ``[daemon] foxglove``): foxglove-sdk's
WebSocket server, read by a protocol client (:mod:`foxglove_client`) that subscribes and decodes
the message frames.

- the daemon on python-can's ``virtual`` interface, fed a shipped recording: the advertised
  channels are the MCAP's (topics, schema names, schema bytes), and the messages received live
  are byte for byte the MCAP's at the same log times; ``/roles`` comes again on subscribing; the
  server is stopped at shutdown;
- ``canest monitor`` and ``canest run`` (the config key) as processes on ``udp_multicast``: the
  server listens on 127.0.0.1 only; the estimates arrive with ``t`` and
  ``estimates.<key>.{value, std, valid}``;
- a port in use and foxglove-sdk missing (an import hook, a real ImportError): one line, exit 2;
- no client: a channel's messages after the first are not formatted; a client that stops
  reading does not hold up the writes.
"""
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest

from canest.config import ConfigError, load_config
from canest.daemon.loop import Daemon
from canest.io.foxglove_live import FoxgloveSink, parse_address
from canest.io.frame_batches import FRAME_BATCHES_TOPIC
from canest.io.frame_batches import decode as decode_frame_batch
from canest.io.json_channels import JsonChannels

from daemon_helpers import ROOT, recorded_frames, write_demo_config
from daemon_process import DaemonProcess, Group, play
from foxglove_client import FoxgloveClient, connect_when_up, free_port, tcp_listen_addresses
from import_hooks import hide_package

EST = "/estimates/velocity"


class _PerFrame(JsonChannels):
    """The per-frame ``/can/frames`` messages (what the live view serves) of frames."""

    def __init__(self):
        super().__init__()
        self.out = []

    def _register(self, topic, schema, data):
        return (topic, schema, data)

    def _add_bytes(self, cid, ns, data):
        self.out.append((cid, ns, data))


def mcap_channels(paths):
    """topic -> (schema name, schema bytes), and (topic, log time) -> message bytes, of MCAP files;
    the frames of ``/can/frame_batches`` also as the ``/can/frames`` message of each (the live
    view serves raw frames one per message)."""
    from mcap.reader import make_reader
    schemas, messages = {}, {}
    per_frame = _PerFrame()
    for p in paths:
        with open(p, "rb") as f:
            for schema, channel, msg in make_reader(f).iter_messages():
                schemas[channel.topic] = (schema.name, schema.data)
                messages[(channel.topic, msg.log_time)] = msg.data
                if channel.topic == FRAME_BATCHES_TOPIC:
                    for fr in decode_frame_batch(msg.data).frames():
                        per_frame.write_frame(fr)
    for (topic, name, data), ns, payload in per_frame.out:
        schemas[topic] = (name, data)
        messages[(topic, ns)] = payload
    return schemas, messages


def check_estimates(msgs, key="vx_mps"):
    """The live estimates carry ``t`` (= the log time) and ``estimates.<key>.{value, std, valid}``."""
    assert msgs, "no estimates received"
    for log_time, m in msgs:
        assert abs(m["t"] * 1e9 - log_time) < 1e3
        e = m["estimates"][key]
        assert isinstance(e["valid"], bool) and set(e) >= {"value", "std", "valid", "t_updated"}
    valid = [m["estimates"][key] for _t, m in msgs if m["estimates"][key]["valid"]]
    assert valid and all(isinstance(e["value"], float) and e["std"] > 0 for e in valid)


def test_daemon_serves_the_mcap_channels_live(tmp_path):
    """The live channels are the MCAP's, byte for byte; raw frames come one per message
    (``/can/frames``), each one a frame of the MCAP's ``/can/frame_batches``."""
    ch = f"fx-{uuid.uuid4().hex[:6]}"
    port = free_port()
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.5")
    out = tmp_path / "logs"
    d = Daemon(load_config(cfg), "virtual", [ch], out, state_path=tmp_path / "params.json",
               foxglove=str(port))
    th = threading.Thread(target=d.run, kwargs={"duration": 60.0})
    th.start()
    frames = recorded_frames(20000)
    halt = threading.Event()
    feeder = None
    try:
        deadline = time.monotonic() + 30
        while d.live is None or not d.links or any(ln.state != "up" for ln in list(d.links.values())):
            assert th.is_alive() and time.monotonic() < deadline, "daemon did not start"
            time.sleep(0.05)
        assert (d.live.host, d.live.port) == ("127.0.0.1", port)

        def feed():
            with can.Bus(interface="virtual", channel=ch) as tx:
                play(tx, frames, seconds=20, stop=halt.is_set)
        feeder = threading.Thread(target=feed)
        feeder.start()
        c = FoxgloveClient(d.live.url)
        c.wait_for(lambda: EST in c.channels and any(t.startswith("/signals/") for t in c.channels),
                   20, "estimates and signals advertised")
        assert c.server_info["name"] == "canest"
        sig = sorted(t for t in c.channels if t.startswith("/signals/"))[0]
        topics = [EST, sig, "/roles", "/log", "/can/frames"]
        c.subscribe(topics)
        c.wait_for(lambda: len(c.received(EST)) >= 100 and c.received("/roles") and c.received(sig),
                   20, "estimates, signals and /roles received")
        advertised = dict(c.channels)
        c.close()
    finally:
        halt.set()
        if feeder is not None:
            feeder.join()
        d.request_stop()
        th.join(timeout=20)
    assert not th.is_alive()
    # stopped with the daemon: the listening socket closes (foxglove-sdk's accept task ends
    # within some ms of stop())
    end = time.monotonic() + 3
    while tcp_listen_addresses(os.getpid(), port):
        assert time.monotonic() < end, "still listening 3 s after the daemon stopped"
        time.sleep(0.01)
    schemas, logged = mcap_channels(sorted(out.glob("canest-*.mcap")))
    for topic in topics:
        a = advertised[topic]
        assert a["encoding"] == "json" and a["schemaEncoding"] == "jsonschema"
        assert (a["schemaName"], a["schema"].encode()) == schemas[topic], topic
    assert set(advertised) <= set(schemas)
    # what came live is what the MCAP holds at the same log time, byte for byte
    for topic in (EST, sig, "/can/frames"):
        got = [(t, p) for tp, t, p in c.messages if tp == topic]
        assert len(got) > 10
        assert all(logged[(topic, t)] == p for t, p in got), topic
    check_estimates(c.received(EST))
    roles_mcap = json.loads(next(v for (tp, _t), v in logged.items() if tp == "/roles"))
    assert c.received("/roles")[0][1]["roles"] == roles_mcap["roles"]


def test_monitor_process_serves_on_localhost(tmp_path):
    group = Group()
    port = free_port()
    cfg = write_demo_config(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "canest", "monitor", "-i", "udp_multicast", "-C", group.addr,
                          "-c", str(cfg), "--duration", "60", "--foxglove", str(port)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=group.env())
    halt = threading.Event()
    feeder = threading.Thread(target=lambda: play(group.bus(), recorded_frames(20000), loop=True, seconds=60,
                                                  stop=halt.is_set))
    try:
        c = connect_when_up(f"ws://127.0.0.1:{port}", alive=lambda: p.poll() is None)
        assert tcp_listen_addresses(p.pid, port) == ["127.0.0.1"]
        feeder.start()
        c.wait_for(lambda: EST in c.channels, 30, "estimates advertised")
        c.subscribe([EST])
        c.wait_for(lambda: len(c.received(EST)) >= 50, 30, "estimates received")
        check_estimates(c.received(EST))
        c.close()
    finally:
        halt.set()
        if feeder.is_alive():
            feeder.join()
        p.send_signal(signal.SIGINT)
        try:
            err = p.communicate(timeout=20)[1]
        except subprocess.TimeoutExpired:
            p.kill()
            err = p.communicate()[1]
        print(err)
    assert p.returncode == 0, err
    assert f"canest monitor: Foxglove live view on ws://127.0.0.1:{port}" in err


def test_daemon_config_key_serves_on_localhost(tmp_path):
    port = free_port()
    cfg = write_demo_config(tmp_path, daemon=f'foxglove = "{port}"\nstatus_interval_s = 0.5')
    d = DaemonProcess.fed(tmp_path, cfg)
    try:
        assert tcp_listen_addresses(d.proc.pid, port) == ["127.0.0.1"]
        c = connect_when_up(f"ws://127.0.0.1:{port}")
        c.wait_for(lambda: EST in c.channels and "/log" in c.channels, 30, "estimates and /log advertised")
        c.subscribe([EST, "/log"])
        c.wait_for(lambda: len(c.received(EST)) >= 50 and any(
            m["message"].startswith("status ") for _t, m in c.received("/log")), 20,
            "estimates and a status line received")
        check_estimates(c.received(EST))
        c.close()
        d.stop()
    finally:
        d.close()
    assert any(m == f"Foxglove live view on ws://127.0.0.1:{port}" for m in d.log())


@pytest.fixture
def port_in_use():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    yield s.getsockname()[1]
    s.close()


def cli(tmp_path, command, *extra, env=None):
    cfg = write_demo_config(tmp_path)
    args = [sys.executable, "-m", "canest", command, "-i", "virtual", "-C", "fx0", "-c", str(cfg), *extra]
    if command == "run":
        args += ["-o", str(tmp_path / "logs"), "--state", str(tmp_path / "params.json"), "--duration", "5"]
    else:
        args += ["--duration", "5"]
    return subprocess.run(args, capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)


@pytest.mark.parametrize("command", ["run", "monitor"])
def test_port_in_use_is_one_line_exit_2(tmp_path, port_in_use, command):
    r = cli(tmp_path, command, "--foxglove", f"127.0.0.1:{port_in_use}")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--foxglove 127.0.0.1:{port_in_use}" in lines[0] and "in use" in lines[0], r.stderr
    assert not (tmp_path / "logs").exists()


HIDE_FOXGLOVE = hide_package('foxglove')


@pytest.mark.parametrize("command", ["run", "monitor"])
def test_without_foxglove_sdk_one_line_names_the_extra(tmp_path, command):
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(HIDE_FOXGLOVE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(shim), os.environ.get("PYTHONPATH", "")])}
    r = cli(tmp_path, command, "--foxglove", str(free_port()), env=env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'canest[foxglove]'" in lines[0], r.stderr
    assert not (tmp_path / "logs").exists()
    # without the option, the package is not needed
    r = cli(tmp_path, command, "--duration", "0.5", env=env)
    assert r.returncode == 0, r.stderr


def test_addresses_and_the_config_key(tmp_path):
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("localhost", "::1:9000", "127.0.0.1:70000", ":9000", "x:y"):
        with pytest.raises(ValueError):
            parse_address(bad)
    assert load_config(write_demo_config(tmp_path)).model.daemon.foxglove is None   # off by default
    with pytest.raises(ConfigError, match="daemon.foxglove"):
        load_config(write_demo_config(tmp_path, daemon='foxglove = "localhost"'))


class CountingSink(FoxgloveSink):
    """The sink, counting the messages it formats and hands to the server."""
    formatted = 0

    def _add_bytes(self, ch, ns, data):
        self.formatted += 1
        super()._add_bytes(ch, ns, data)


def test_no_client_no_formatting_and_a_stalled_client_does_not_block(tmp_path):
    from canest.estimators.base import Estimate
    loaded = load_config(write_demo_config(tmp_path))
    sink = CountingSink("127.0.0.1", 0, roles=loaded.roles)
    frames = recorded_frames(20000)
    try:
        assert sink.formatted == 1   # /roles
        ests = [Estimate("vx_mps", 1.0, 0.1, True, 0.0)]
        for k in range(1000):
            sink.write_estimates(k * 0.01, "velocity", ests)
            sink.write_frame(frames[k])
            sink.log(k * 0.01, "info", "x")
        assert sink.formatted == 1 + 3   # the first message of each channel advertises it
        c = FoxgloveClient(sink.url)
        c.wait_for(lambda: {EST, "/can/frames"} <= set(c.channels), 5, "channels advertised")
        c.subscribe(["/can/frames"])
        c.wait_for(lambda: sink._live["/can/frames"].has_sinks(), 5, "the subscription")
        # a client that reads nothing more: the server drops for it, the writes do not wait
        t0 = time.monotonic()
        for f in frames:
            sink.write_frame(f)
            sink.write_estimates(f.timestamp, "velocity", ests)
        took = time.monotonic() - t0
        assert sink.formatted == 1 + 3 + len(frames)   # only the subscribed channel's
        assert took < 5.0, took
        c.close()
    finally:
        sink.close()
