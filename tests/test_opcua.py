"""The OPC UA server (OPC 40020): its address space as a client written against the specification finds it,
the crane moved by MoveTo (asyncua and node-opcua clients, a lockstep simulated crane), anonymous sessions
refused the methods, a wrong password refused and audited; the installed `cranegw demo --opcua` and
`cranegw opcua-passwd`."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography.x509.oid import ExtendedKeyUsageOID

from cranegw.cli.demo import LocalCrane
from cranegw.cli.operator import format_status
from cranegw.config import Config, load_config, with_overrides
from cranegw.core.scurve import PositioningReference, SCurve, reference_curve
from cranegw.core.zones import Zone
from cranegw.daemon.opcua import CRANES_URI, DI_URI, ROBOTICS_URI, OpcUaError, OpcUaServer
from cranegw.daemon.opcuausers import UsersFileError, check_password, hash_password, read_users, set_password
from cranegw.gateway import GatewayState
from cranegw.gateway.duty import DutyCounters
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC
from cranegw.log.reader import read_messages
from devtools.viewers import node_opcua_client

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = Path(sys.executable).with_name("cranegw")
USER, PASSWORD = "operator", "s3cret-crane"
HOIST = load_config(ROOT / "config/hoist.yaml")
# a request's timeout: the lockstep crane shares the test's event loop and the machine's two cores
CLIENT_TIMEOUT_S = 30.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _users(tmp_path: Path) -> Path:
    """A users file written by the installed `cranegw opcua-passwd`."""
    path = tmp_path / "opcua-users"
    out = subprocess.run([str(CRANEGW), "opcua-passwd", str(path), USER, "--password-stdin"], input=PASSWORD + "\n",
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return path


def _config(tmp_path: Path, **daemon: object) -> Config:
    return with_overrides(Config(), daemon={"tick_source": "lockstep", "opcua_users": str(_users(tmp_path)),
                                            "opcua_state_dir": str(tmp_path / "state"), **daemon})


async def _client_certificate(tmp_path: Path) -> tuple[Path, Path]:
    key, cert = tmp_path / "client-key.pem", tmp_path / "client-cert.der"
    await setup_self_signed_certificate(key, cert, "urn:cranegw:test-client", "localhost",
                                        [ExtendedKeyUsageOID.CLIENT_AUTH], {"commonName": "cranegw test client"})
    return key, cert


async def _secure_client(url: str, tmp_path: Path, user: str | None = None, password: str | None = None) -> Client:
    client = Client(url, timeout=CLIENT_TIMEOUT_S)
    key, cert = await _client_certificate(tmp_path)
    await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                              mode=ua.MessageSecurityMode.SignAndEncrypt)
    if user is not None:
        client.set_user(user)
        client.set_password(password)
    return client


class _Served:
    """A lockstep simulated crane with an OPC UA server on a free loopback port; audits collected."""

    def __init__(self, cfg: Config):
        self.crane = LocalCrane(cfg)
        self.audits: list[tuple[str, dict]] = []
        self.server = OpcUaServer(self.crane.cfg, self.crane.daemon, f"127.0.0.1:{_free_port()}",
                                  lambda message, data: self.audits.append((message, data)), "crane1")
        self.url = self.server.endpoint

    async def __aenter__(self) -> _Served:
        self.server.attach()
        await asyncio.get_running_loop().run_in_executor(None, self.server.start)
        await self.crane.__aenter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.crane.__aexit__(*exc)
        self.server.close()


async def _path(client: Client, start: object, *names: str) -> object:
    return await start.get_child(list(names))


async def _crane_nodes(client: Client) -> dict:
    uris = await client.get_namespace_array()
    di, rob, own = uris.index(DI_URI), uris.index(ROBOTICS_URI), uris.index("urn:cranegw:crane1")
    crane = await client.nodes.objects.get_child([f"{di}:DeviceSet", f"{own}:crane1"])
    axis = await crane.get_child([f"{rob}:MotionDevices", f"{own}:Trolley", f"{rob}:Axes", f"{own}:trolley"])
    return {"uris": uris, "di": di, "rob": rob, "own": own, "crane": crane, "axis": axis,
            "position": await axis.get_child([f"{di}:ParameterSet", f"{rob}:ActualPosition"]),
            "state": await crane.get_child([f"{own}:Gateway", f"{own}:State"])}


def test_duty_counters_count_enabled_time_and_finished_moves():
    duty = DutyCounters.from_dict({"operating_hours": 2.0, "move_cycles": 5})
    for now, old, new in ((10.0, "DISABLED", "HOLDING"), (12.0, "HOLDING", "MOVING"), (20.0, "MOVING", "HOLDING"),
                          (25.0, "HOLDING", "MOVING"), (26.0, "MOVING", "FAULT"), (40.0, "FAULT", "DISABLED")):
        duty.on_state(now, old, new)
    assert duty.move_cycles == 6                         # the faulted move is no cycle
    assert duty.operating_hours(100.0) == pytest.approx(2.0 + 16.0 / 3600)
    duty.on_state(50.0, "DISABLED", "HOLDING")
    assert duty.as_dict(60.0) == {"operating_hours": pytest.approx(2.0 + 26.0 / 3600), "move_cycles": 6,
                                  "load_spectrum_h": [], "load_cubic_h": 0.0, "load_spectrum_factor": None}
    with pytest.raises(ValueError):
        DutyCounters.from_dict({"operating_hours": -1, "move_cycles": 1})


def test_the_load_spectrum_is_the_time_per_load_class_and_km_its_cubic_mean():
    duty = DutyCounters(measured_load=True)
    assert duty.spectrum_factor() is None
    for seconds, fraction in ((3600.0, 0.25), (1800.0, 0.95), (1800.0, 1.3), (900.0, -0.02)):
        duty.on_load(seconds, fraction)
    saved = duty.as_dict(0.0)
    assert saved["load_spectrum_h"] == pytest.approx([0.25, 0, 1.0, 0, 0, 0, 0, 0, 0, 1.0])
    # ISO 4301-1's km: Σ fraction³ · time fraction, the slack rope counted as no load
    assert saved["load_spectrum_factor"] == pytest.approx((0.25 ** 3 + 0.5 * 0.95 ** 3 + 0.5 * 1.3 ** 3) / 2.25)
    again = DutyCounters.from_dict(json.loads(json.dumps(saved)), measured_load=True)
    assert again.spectrum_factor() == pytest.approx(saved["load_spectrum_factor"])
    # no hoist drive measures the load: nothing added, but a saved spectrum is kept
    kept = DutyCounters.from_dict(saved, measured_load=False)
    kept.on_load(3600.0, 0.5)
    assert kept.as_dict(0.0)["load_spectrum_h"] == pytest.approx(saved["load_spectrum_h"])
    assert DutyCounters(measured_load=False).as_dict(0.0)["load_spectrum_h"] == []
    with pytest.raises(ValueError):
        DutyCounters.from_dict({**saved, "load_spectrum_h": [1.0, 2.0]})


def test_a_damaged_duty_file_stops_the_server_and_is_kept(tmp_path):
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / "duty.json").write_text("{not json")
    cfg = with_overrides(Config(), daemon={"opcua_state_dir": str(tmp_path / "state")})
    with pytest.raises(OpcUaError, match="move the file away"):
        OpcUaServer(cfg, None, "127.0.0.1:0")
    assert (tmp_path / "state" / "duty.json").read_text() == "{not json"


@pytest.mark.parametrize("length_m", [0.6, 8.0])
def test_a_slower_curve_mid_move_sheds_the_speed_within_ka_and_still_arrives(length_m):
    """The reference under a speed limit, asked at every stage of a move: speed and position continuous, the
    acceleration within 2·ka, the excess shed on the carry (time constant T: the old curve's 1/(4·k1), or
    longer where ka needs it) and within 2 % of the limit after 8·T, the target reached exactly."""
    curve = reference_curve(Config().planner.reference)
    slow = SCurve.from_bounds(0.05, curve.acceleration_bound_m_s2, curve.epsilon)
    for limited_at in (0.3, 1.0, 1.8, 2.5, 3.0, 3.5, 5.0):
        ref = PositioningReference(curve, (0.0,))
        ref.retarget(0.0, (length_m,))
        (x0, v0, _), = ref.sample(limited_at)
        ref.retarget(limited_at, (length_m,), slow)
        (x1, v1, _), = ref.sample(limited_at)
        assert (x1, v1) == pytest.approx((x0, v0), abs=1e-12)
        samples = [ref.sample(limited_at + k * 0.005)[0] for k in range(1, 40_000)]
        assert max(abs(a) for _, _, a in samples) <= 2.0 * curve.acceleration_bound_m_s2
        shed_s = 8.0 * max(0.25 / curve.k1, (v0 - 0.05) / curve.acceleration_bound_m_s2)
        assert max(v for k, (_, v, _) in enumerate(samples, 1) if k * 0.005 > shed_s) < 1.02 * 0.05
        assert ref.sample(limited_at + 400.0)[0] == (length_m, 0.0, 0.0)


def test_passwords_are_stored_hashed_and_checked(tmp_path):
    stored = hash_password("correct horse")
    assert "correct horse" not in stored and stored.startswith("scrypt$")
    assert check_password(stored, "correct horse") and not check_password(stored, "correct hors")
    assert hash_password("x") != hash_password("x")      # salted
    path = tmp_path / "users"
    set_password(path, "alice", "one")
    set_password(path, "bob", "two")
    set_password(path, "alice", "three")
    users = read_users(path)
    assert list(users) == ["alice", "bob"] and check_password(users["alice"], "three")
    assert path.stat().st_mode & 0o777 == 0o640
    path.write_text("alice:plain-text-password\n")
    with pytest.raises(UsersFileError, match="line 1"):
        read_users(path)


@pytest.mark.slow
def test_asyncua_client_browses_reads_subscribes_and_moves_the_crane(tmp_path):
    """Anonymous (on the None endpoint the config allows): the OPC 40020 types and browse names, the axis read,
    the position subscribed; methods refused. A user over Basic256Sha256 SignAndEncrypt: Enable and MoveTo,
    audited, the crane arrives; a wrong password is refused and audited."""
    cfg = _config(tmp_path, opcua_security_none=True)

    async def scenario() -> None:
        async with _Served(cfg) as served:
            async with Client(served.url, timeout=CLIENT_TIMEOUT_S) as anonymous:
                nodes = await _crane_nodes(anonymous)
                assert {DI_URI, ROBOTICS_URI, CRANES_URI} <= set(nodes["uris"])
                ch = nodes["uris"].index(CRANES_URI)
                kind = anonymous.get_node(await nodes["crane"].read_type_definition())
                assert await kind.read_browse_name() == ua.QualifiedName("CraneMotionDeviceSystemType", ch)
                assert (await anonymous.get_node(await nodes["axis"].read_type_definition()).read_browse_name()
                        == ua.QualifiedName("CraneAxisType", ch))
                # the spec's numeric type ids; CraneAxisType derives from Robotics' AxisType
                assert await nodes["axis"].read_type_definition() == ua.NodeId(1369, ch)
                parent, = await anonymous.get_node(ua.NodeId(1369, ch)).get_references(
                    ua.ObjectIds.HasSubtype, ua.BrowseDirection.Inverse)
                assert parent.BrowseName == ua.QualifiedName("AxisType", nodes["rob"])
                assert parent.NodeId == ua.NodeId(16601, nodes["rob"])
                mode = await nodes["crane"].get_child([f"{nodes['di']}:ParameterSet", f"{ch}:CraneOperationalMode"])
                assert await mode.read_value() == 2      # SEMIAUTOMATIC
                load = await _path(anonymous, nodes["crane"], f"{nodes['rob']}:MotionDevices", f"{nodes['own']}:Hoist",
                                   f"{nodes['rob']}:Axes", f"{nodes['own']}:hoist", f"{ch}:ActualLoad",
                                   f"{nodes['rob']}:Mass")
                assert await load.read_value() == cfg.crane.payload_mass_kg
                functions = await nodes["axis"].get_child([f"{nodes['di']}:ParameterSet", f"{ch}:CraneAxisFunction"])
                assert 4 in await functions.read_value()        # ANTISWAY active
                seen: list[float] = []

                class Handler:
                    def datachange_notification(self, node: object, value: float, data: object) -> None:
                        seen.append(value)

                subscription = await anonymous.create_subscription(50, Handler())
                await subscription.subscribe_data_change(nodes["position"])
                with pytest.raises(ua.UaError, match="BadUserAccessDenied"):
                    await nodes["crane"].call_method(f"{nodes['own']}:Enable")
                assert served.crane.daemon.gateway.state is GatewayState.DISABLED
                wrong = await _secure_client(served.url, tmp_path, USER, "not-the-password")
                with pytest.raises(ua.UaError, match="BadUserAccessDenied"):
                    await wrong.connect()
                client = await _secure_client(served.url, tmp_path, USER, PASSWORD)
                async with client:
                    user_nodes = await _crane_nodes(client)
                    accepted, message = await user_nodes["crane"].call_method(f"{nodes['own']}:Enable")
                    assert accepted, message
                    deadline = time.monotonic() + 60
                    while served.crane.daemon.gateway.state is not GatewayState.HOLDING:
                        assert time.monotonic() < deadline
                        await asyncio.sleep(0.05)
                    accepted, message = await user_nodes["axis"].call_method(
                        f"{nodes['own']}:MoveTo", ua.Variant(0.5, ua.VariantType.Double))
                    assert accepted and "0.5" in message
                    while not (await user_nodes["state"].read_value() == "HOLDING"
                               and abs(await user_nodes["position"].read_value() - 0.5) < 0.002):
                        assert time.monotonic() < deadline, "the crane did not arrive"
                        await asyncio.sleep(0.1)
                    accepted, message = await user_nodes["axis"].call_method(
                        f"{nodes['own']}:MoveTo", ua.Variant(99.0, ua.VariantType.Double))
                    assert not accepted and "travel limits" in message
                await subscription.delete()
            assert seen and seen[0] < 0.1 and max(seen) > 0.45
        # the duty counters saved at the end, and served again by the next start
        saved = json.loads((tmp_path / "state" / "duty.json").read_text())
        assert saved["move_cycles"] == 1 and saved["operating_hours"] > 0
        async with _Served(cfg) as again, Client(again.url, timeout=CLIENT_TIMEOUT_S) as anonymous:
            own = (await anonymous.get_namespace_array()).index("urn:cranegw:crane1")
            crane = (await _crane_nodes(anonymous))["crane"]
            await asyncio.sleep(0.5)
            assert await (await crane.get_child([f"{own}:Duty", f"{own}:MoveCycles"])).read_value() == 1
            hours = await (await crane.get_child([f"{own}:Duty", f"{own}:OperatingHours"])).read_value()
            assert hours == pytest.approx(saved["operating_hours"])
        messages = [message for message, _ in served.audits]
        assert any("anonymous session refused" in m for m in messages)
        assert any(f"log-in of '{USER}' refused: wrong password" in m for m in messages)
        assert any(f"trolley MoveTo by {USER}: accepted" in m for m in messages)
        assert any(f"trolley MoveTo by {USER}: refused" in m for m in messages)
        assert any(f"Enable by {USER}: accepted" in m for m in messages)

    asyncio.run(scenario())


@pytest.mark.slow
def test_without_the_none_endpoint_an_unsecured_client_gets_nothing(tmp_path):
    cfg = _config(tmp_path)

    async def scenario() -> None:
        async with _Served(cfg) as served:
            endpoints = await Client(served.url, timeout=CLIENT_TIMEOUT_S).connect_and_get_server_endpoints()
            assert {e.SecurityPolicyUri.rpartition("#")[2] for e in endpoints} == {"Basic256Sha256"}
            assert {e.SecurityMode for e in endpoints} == {ua.MessageSecurityMode.Sign,
                                                           ua.MessageSecurityMode.SignAndEncrypt}
            with pytest.raises(Exception):   # noqa: B017 (the unsecured channel is refused, however asyncua words it)
                async with Client(served.url, timeout=10):
                    pass
            taken = OpcUaServer(served.crane.cfg, served.crane.daemon, f"127.0.0.1:{served.server.port}")
            with pytest.raises(OSError, match="address already in use"):
                await asyncio.get_running_loop().run_in_executor(None, taken.start)
        assert (tmp_path / "state" / "opcua" / "server-cert.der").is_file()

    asyncio.run(scenario())


@pytest.mark.slow
def test_node_opcua_client_browses_subscribes_and_moves_the_crane(tmp_path):
    """node-opcua, an independent implementation, over Basic256Sha256 SignAndEncrypt with a user."""
    cfg = _config(tmp_path)

    async def scenario() -> dict:
        async with _Served(cfg) as served:
            command = node_opcua_client(served.url, USER, PASSWORD, 0.4, tmp_path / "pki")
            process = await asyncio.create_subprocess_exec(*command, stdout=asyncio.subprocess.PIPE,
                                                           stderr=asyncio.subprocess.PIPE)
            out, err = await asyncio.wait_for(process.communicate(), 300)
            assert process.returncode == 0, err.decode()[-3000:]
            result, = (json.loads(line.removeprefix("RESULT ")) for line in out.decode().splitlines()
                       if line.startswith("RESULT "))
            assert abs(served.crane.daemon.gateway.axes[0].target - 0.4) < 1e-12
            return result

    result = asyncio.run(scenario())
    assert result["crane"] == "crane1"
    assert result["crane_type"] == CRANES_URI + "CraneMotionDeviceSystemType"
    assert result["enable"][:2] == ["Good", True]
    assert result["move"][:2] == ["Good", True]
    assert result["state_after"] == "HOLDING" and abs(result["position_after_m"] - 0.4) < 0.005
    assert result["position_before_m"] < 0.01
    assert result["subscribed_values"] >= 3 and result["subscribed_max_m"] > 0.35


@pytest.mark.slow
def test_installed_demo_serves_the_crane_while_it_runs(tmp_path):
    """`cranegw demo --opcua 127.0.0.1:PORT`: a client reads the trolley moving while the demo runs."""
    port = _free_port()
    demo = subprocess.Popen([str(CRANEGW), "demo", "--opcua", f"127.0.0.1:{port}", "--duration", "25", "--json",
                             "--log-dir", str(tmp_path / "logs")], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)

    async def watch() -> list[float]:
        deadline = time.monotonic() + 120
        while True:     # anonymous, on the secured endpoint (the demo offers no other)
            try:
                client = await _secure_client(f"opc.tcp://127.0.0.1:{port}/", tmp_path)
                await client.connect()
                break
            except (OSError, TimeoutError, ua.UaError):
                assert demo.poll() is None, demo.communicate()
                assert time.monotonic() < deadline, "no OPC UA server"
                await asyncio.sleep(0.2)
        positions = []
        try:
            uris = await client.get_namespace_array()
            di, rob, own = uris.index(DI_URI), uris.index(ROBOTICS_URI), uris.index("urn:cranegw:demo")
            position = await client.nodes.objects.get_child(
                [f"{di}:DeviceSet", f"{own}:demo", f"{rob}:MotionDevices", f"{own}:Trolley", f"{rob}:Axes",
                 f"{own}:trolley", f"{di}:ParameterSet", f"{rob}:ActualPosition"])
            while demo.poll() is None and len(positions) < 200:
                try:
                    positions.append(await position.read_value())
                except (ua.UaError, ConnectionError, TimeoutError):
                    break       # the demo ended
                await asyncio.sleep(0.05)
        finally:
            with contextlib.suppress(ConnectionError, OSError, TimeoutError):
                await client.disconnect()
        return positions

    try:
        positions = asyncio.run(watch())
        out, err = demo.communicate(timeout=180)
    finally:
        demo.kill()
    assert demo.returncode == 0, err[-2000:]
    assert json.loads(out)["settled"] is True
    assert len(positions) >= 2 and max(positions) > min(positions)
    assert (tmp_path / "cranegw-state" / "opcua" / "server-cert.der").is_file()  # created on first start
    assert f"OPC UA at opc.tcp://127.0.0.1:{port}/" in err


@pytest.mark.slow
def test_installed_run_serves_opcua_and_audits_into_its_log(tmp_path):
    """`cranegw run --opcua` (lockstep, the simulated drive on a hub): a user moves the crane; a wrong password
    and every call are audited in the MCAP log; SIGTERM ends it cleanly."""
    users = _users(tmp_path)
    config = tmp_path / "crane1.yaml"
    config.write_text(f"daemon:\n  opcua_users: {users}\n  opcua_state_dir: {tmp_path / 'state'}\n")
    port = _free_port()
    url = f"opc.tcp://127.0.0.1:{port}/"
    procs = []
    with running_hub() as channel:
        bus = f"remote:{channel}"
        try:
            procs.append(subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus, "--lockstep"], cwd=ROOT,
                                          stderr=subprocess.DEVNULL))
            gateway = subprocess.Popen([str(CRANEGW), "run", "--config", str(config), "--bus", bus, "--tick-source",
                                        "lockstep", "--socket", str(tmp_path / "gw.sock"), "--log-dir",
                                        str(tmp_path / "logs"), "--opcua", f"127.0.0.1:{port}"],
                                       cwd=tmp_path, stderr=subprocess.PIPE, text=True)
            procs.append(gateway)

            async def scenario() -> None:
                deadline = time.monotonic() + 90
                while True:
                    try:
                        wrong = await _secure_client(url, tmp_path, USER, "guess")
                        await wrong.connect()
                        raise AssertionError("a wrong password was let in")
                    except ua.UaError as exc:
                        assert "BadUserAccessDenied" in str(exc)
                        break
                    except (OSError, TimeoutError):
                        assert gateway.poll() is None and time.monotonic() < deadline, "no OPC UA server"
                        await asyncio.sleep(0.3)
                client = await _secure_client(url, tmp_path, USER, PASSWORD)
                async with client:
                    uris = await client.get_namespace_array()
                    di, rob, own = uris.index(DI_URI), uris.index(ROBOTICS_URI), uris.index("urn:cranegw:crane1")
                    crane = await client.nodes.objects.get_child([f"{di}:DeviceSet", f"{own}:crane1"])
                    axis = await crane.get_child([f"{rob}:MotionDevices", f"{own}:Trolley", f"{rob}:Axes",
                                                  f"{own}:trolley"])
                    position = await axis.get_child([f"{di}:ParameterSet", f"{rob}:ActualPosition"])
                    state = await crane.get_child([f"{own}:Gateway", f"{own}:State"])
                    while not (await crane.call_method(f"{own}:Enable"))[0]:   # refused until the first frames
                        assert time.monotonic() < deadline
                        await asyncio.sleep(0.3)
                    while await state.read_value() != "HOLDING":
                        assert time.monotonic() < deadline
                        await asyncio.sleep(0.1)
                    accepted, message = await axis.call_method(f"{own}:MoveTo", ua.Variant(0.3, ua.VariantType.Double))
                    assert accepted, message
                    while not (await state.read_value() == "HOLDING" and abs(await position.read_value() - 0.3) < 2e-3):
                        assert time.monotonic() < deadline, "the crane did not arrive"
                        await asyncio.sleep(0.2)

            asyncio.run(scenario())
            gateway.send_signal(signal.SIGTERM)
            _, err = gateway.communicate(timeout=60)
            assert gateway.returncode == 0, err[-3000:]
        finally:
            for p in procs:
                p.terminate()
                p.wait(20)
    events = [m for _, _, m in read_messages(tmp_path / "logs", [EVENT_TOPIC])]
    audits = [e for e in events if e["kind"] == "audit" and e["data"].get("server") == "opcua"]
    assert any(e["data"]["reason"] == "login" and "wrong password" in e["message"] for e in audits), audits
    assert any(e["data"].get("method") == "trolley MoveTo" and e["data"]["accepted"] for e in audits), audits
    commands = [e for e in events if e["kind"] == "command" and e["data"]["command"] == "move"]
    assert commands and commands[-1]["data"]["accepted"] and commands[-1]["data"]["target"] == 0.3
    assert "OPC UA server opc.tcp://127.0.0.1:" in err


@pytest.mark.slow
def test_a_limitation_request_slows_a_running_move(tmp_path):
    """SetSpeedLimit during a move (OPC 40020's limitation request): the move decelerates to the limit at once,
    smoothly, keeps it, and still arrives; ExternalControlRequest and SpeedLimitDirPlus show it; the control
    socket's `limit` is the same request."""
    cfg = _config(tmp_path)
    limit_m_s = 0.05
    records: list[dict] = []

    async def scenario() -> tuple[float, list]:
        async with _Served(cfg) as served:
            daemon = served.crane.daemon
            daemon.on_tick.append(records.append)
            client = await _secure_client(served.url, tmp_path, USER, PASSWORD)
            async with client:
                nodes = await _crane_nodes(client)
                own, ch, di = nodes["own"], nodes["uris"].index(CRANES_URI), nodes["di"]
                request = await nodes["crane"].get_child([f"{di}:ParameterSet", f"{ch}:ExternalControlRequest"])
                plus = await nodes["axis"].get_child([f"{di}:ParameterSet", f"{ch}:SpeedLimitDirPlus"])
                assert (await nodes["crane"].call_method(f"{own}:Enable"))[0]
                # a hang guard only: the crane runs in lockstep, 12 s of crane time at the limit take what the
                # loaded machine gives them (the whole suite beside the server: over 60 s seen)
                deadline = time.monotonic() + 300
                while daemon.gateway.state is not GatewayState.HOLDING:
                    assert time.monotonic() < deadline
                    await asyncio.sleep(0.05)
                assert (await nodes["axis"].call_method(f"{own}:MoveTo", ua.Variant(0.6, ua.VariantType.Double)))[0]
                while not records or records[-1]["reference_velocity_m_s"] < 1.2 * limit_m_s:
                    assert time.monotonic() < deadline
                    await asyncio.sleep(0.01)
                accepted, message = await nodes["crane"].call_method(f"{own}:SetSpeedLimit",
                                                                     ua.Variant(limit_m_s, ua.VariantType.Double))
                assert accepted and daemon.gateway.state is GatewayState.MOVING, message
                limited_at = daemon.gateway.last_tick
                await asyncio.sleep(0.5)
                assert await request.read_value() == 1                 # REQUESTED_AND_CONTROL_ACTIVE
                assert await plus.read_value() == limit_m_s
                while daemon.gateway.state is GatewayState.MOVING:
                    assert time.monotonic() < deadline, "the move did not end"
                    await asyncio.sleep(0.05)
                status = daemon.request("status")
                assert (await nodes["crane"].call_method(f"{own}:ClearSpeedLimit"))[0]
                await asyncio.sleep(0.5)
                assert await request.read_value() == 0
            assert daemon.request("limit", 0.0)["ok"] is False and daemon.request("limit", 0.1)["ok"]
            return limited_at, status

    limited_at, status = asyncio.run(scenario())
    assert status["state"] == "HOLDING" and abs(status["trolley_position_m"] - 0.6) < 2e-3, status
    before = [r for r in records if r["time_s"] <= limited_at]
    after = [r for r in records if r["time_s"] > limited_at]
    assert max(r["reference_velocity_m_s"] for r in before) > 1.2 * limit_m_s
    # at once: from the next tick on the reference decelerates, smoothly (no step in speed), within 1 s
    assert after[0]["reference_acceleration_m_s2"] < 0
    # controlled: the speed continuous, shed at most at the planner's bound ka, at the limit after 8 time constants
    # of the carry (the old curve's 1/(4·k1), or longer where ka needs it)
    curve = reference_curve(cfg.planner.reference)
    ka, speed = curve.acceleration_bound_m_s2, before[-1]["reference_velocity_m_s"]
    speeds = [r["reference_velocity_m_s"] for r in [before[-1], *after]]
    assert max(abs(b - a) for a, b in itertools.pairwise(speeds)) <= 1.05 * ka * cfg.daemon.period_s
    shed_s = 8.0 * max(0.25 / curve.k1, (speed - limit_m_s) / ka)
    assert max(r["reference_velocity_m_s"] for r in after if r["time_s"] > limited_at + shed_s) < 1.02 * limit_m_s
    assert max(abs(r["swing_angle_rad"]) for r in after) < math.radians(1.0)


@pytest.mark.slow
def test_a_server_process_that_dies_is_reported_and_the_crane_runs_on(tmp_path):
    """SIGKILL to the OPC UA server's process: an `opcua` event, the status says it is down, the daemon ticks on
    and takes commands; nothing restarts it."""
    cfg = _config(tmp_path)
    events: list = []

    async def scenario() -> dict:
        async with _Served(cfg) as served:
            daemon = served.crane.daemon
            daemon.on_event.append(events.append)
            records: list[dict] = []
            daemon.on_tick.append(records.append)
            assert daemon.request("status")["opcua"]["running"] is True
            os.kill(served.server.pid, signal.SIGKILL)
            deadline = time.monotonic() + 60
            while not any(e.kind == "opcua" for e in events):
                assert time.monotonic() < deadline, "the death was not reported"
                await asyncio.sleep(0.05)
            assert not served.crane.finished(), served.crane.ended_because()
            ticks = len(records)
            while not daemon.request("enable")["ok"]:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.1)
            while daemon.gateway.state is not GatewayState.HOLDING:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.05)
            while len(records) < ticks + 100:
                assert not served.crane.finished(), served.crane.ended_because()
                assert time.monotonic() < deadline, "the daemon stopped ticking"
                await asyncio.sleep(0.05)
            with pytest.raises(OSError):
                async with Client(served.url, timeout=5):
                    pass
            return daemon.request("status")["opcua"]

    status = asyncio.run(scenario())
    assert status["running"] is False and status["exit_status"] == -signal.SIGKILL
    shown = format_status({"opcua": status, "state": "HOLDING", "trolley_position_m": 0.0})
    assert f"opcua      {status['endpoint']} DOWN (exit status -9)" in shown
    died, = (e for e in events if e.kind == "opcua")
    assert "down" in died.message and died.data["running"] is False


@pytest.mark.slow
def test_a_server_process_that_does_not_read_costs_the_tick_only_dropped_snapshots(tmp_path):
    """The server's process stopped (SIGSTOP): the pipe fills, snapshots are dropped and counted, the daemon ticks
    on; continued, the server serves the crane's state again."""
    cfg = _config(tmp_path, opcua_rate_hz=100.0, opcua_security_none=True)

    async def scenario() -> None:
        async with _Served(cfg) as served:
            daemon, server = served.crane.daemon, served.server
            deadline = time.monotonic() + 60
            while server.snapshots < 2:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.01)
            records: list[dict] = []
            daemon.on_tick.append(records.append)
            os.kill(server.pid, signal.SIGSTOP)
            try:
                ticks = len(records)
                while server.dropped == 0:
                    assert time.monotonic() < deadline, "no snapshot dropped: the pipe never filled"
                    await asyncio.sleep(0.05)
                sent, dropped = server.snapshots, server.dropped
                await asyncio.sleep(0.5)
                assert server.dropped > dropped and len(records) > ticks + 100
                assert daemon.request("status")["opcua"]["dropped"] == server.dropped
            finally:
                os.kill(server.pid, signal.SIGCONT)
            while server.snapshots <= sent + 5:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.05)
            while not daemon.request("enable")["ok"]:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.1)
            async with Client(served.url, timeout=CLIENT_TIMEOUT_S) as client:
                state = (await _crane_nodes(client))["state"]
                while await state.read_value() != daemon.gateway.state.name:
                    assert time.monotonic() < deadline, "the server did not catch up"
                    await asyncio.sleep(0.1)
            assert daemon.request("status")["opcua"]["running"] is True

    asyncio.run(scenario())


def test_load_spectrum_and_protective_functions_on_a_hoist_crane_with_zones(tmp_path):
    """config/hoist.yaml (a hoist drive, two zones), the payload 45 % of the rated load: the load spectrum fills
    the class of the measured tension's mass and km is its cube, kept across a restart; ANTICOLLISION and
    MOTION_LIMITER under ProtectiveFunctions with ProtectsAxis, enabled while the crane is; a zone put under the
    hanging load trips the anticollision, which shows active with its last trip."""
    rated_kg = HOIST.crane.payload_mass_kg / 0.45     # the load in the middle of class 4 (0.4 … 0.5)
    cfg = with_overrides(HOIST, crane={"rated_load_kg": rated_kg},
                         daemon={"tick_source": "lockstep", "opcua_state_dir": str(tmp_path / "state"),
                                 "opcua_security_none": True})

    async def scenario() -> None:
        async with _Served(cfg) as served, Client(served.url, timeout=CLIENT_TIMEOUT_S) as client:
            nodes = await _crane_nodes(client)
            ch, di, own = nodes["uris"].index(CRANES_URI), nodes["di"], nodes["own"]
            duty = await nodes["crane"].get_child([f"{own}:Duty"])
            spectrum = await duty.get_child([f"{own}:LoadSpectrum"])
            factor = await duty.get_child([f"{own}:LoadSpectrumFactor"])
            assert await (await duty.get_child([f"{own}:RatedLoad"])).read_value() == rated_kg
            functions = await nodes["crane"].get_child([f"{ch}:ProtectiveFunctions"])
            anticollision = await functions.get_child([f"{own}:Anticollision"])
            travel = await functions.get_child([f"{own}:TravelLimits"])
            for function, mode in ((anticollision, 4), (travel, 3)):     # ANTICOLLISION, MOTION_LIMITER
                assert await function.read_type_definition() == ua.NodeId(1462, ch)
                assert await (await function.get_child([f"{ch}:ProtectiveFunctionMode"])).read_value() == mode
                protected = await function.get_referenced_nodes(ua.NodeId(4001, ch))
                assert [node.nodeid for node in protected] == [nodes["axis"].nodeid]
            params = {name: await anticollision.get_child([f"{di}:ParameterSet", f"{ch}:{name}"])
                      for name in ("Enabled", "Active")}
            travel_enabled = await travel.get_child([f"{di}:ParameterSet", f"{ch}:Enabled"])
            last_trip = await anticollision.get_child([f"{di}:ParameterSet", f"{own}:LastTrip"])
            deadline = time.monotonic() + 60
            while not await travel_enabled.read_value():       # the server's process has its first snapshot
                assert time.monotonic() < deadline, "the server never applied a snapshot"
                await asyncio.sleep(0.05)
            assert not await params["Enabled"].read_value()
            gateway = served.crane.daemon.gateway
            assert served.crane.daemon.request("enable")["ok"]
            while not (await params["Enabled"].read_value() and sum(await spectrum.read_value()) > 2.0 / 3600):
                assert time.monotonic() < deadline, "the spectrum did not fill"
                await asyncio.sleep(0.1)
            assert await travel_enabled.read_value() and not await params["Active"].read_value()
            assert await last_trip.read_value() == ""
            hours = await spectrum.read_value()
            fraction = HOIST.crane.payload_mass_kg / rated_kg
            assert hours.index(max(hours)) == int(fraction * 10) and max(hours) > 0.95 * sum(hours)
            assert await factor.read_value() == pytest.approx(fraction ** 3, rel=0.1)
            # a pallet under the hanging load, 5 cm below it, margin 0.2 m (past the socket's refusal)
            x = gateway.axes[0].target if gateway.axes[0].target is not None else 0.0
            hook_m = cfg.crane.suspension_height_m - cfg.crane.rope_length_m
            gateway.zones.add(Zone("pallet", (x - 0.1, x + 0.1), None, hook_m - 0.05, 0.2, fixed=False))
            while not await params["Active"].read_value():
                assert time.monotonic() < deadline, "the anticollision did not show its trip"
                await asyncio.sleep(0.1)
            assert "pallet" in await last_trip.read_value()
            assert await (await anticollision.get_child([f"{di}:ParameterSet", f"{own}:LastTripTime"])).read_value() > 0
        saved = json.loads((tmp_path / "state" / "duty.json").read_text())
        assert sum(saved["load_spectrum_h"]) >= sum(hours)
        async with _Served(cfg) as again, Client(again.url, timeout=CLIENT_TIMEOUT_S) as client:
            own = (await client.get_namespace_array()).index("urn:cranegw:crane1")
            duty = await (await _crane_nodes(client))["crane"].get_child([f"{own}:Duty"])
            await asyncio.sleep(0.5)
            served_again = await (await duty.get_child([f"{own}:LoadSpectrum"])).read_value()
            assert sum(served_again) >= sum(saved["load_spectrum_h"])

    asyncio.run(scenario())


def test_without_a_hoist_drive_the_load_spectrum_is_empty_and_a_travel_limit_fault_is_the_motion_limiter(tmp_path):
    """No hoist drive: the spectrum empty, saying why, no km. The simulated trolley put past its travel limit:
    the FAULT shows as MOTION_LIMITER (TravelLimits) active."""
    cfg = _config(tmp_path, opcua_security_none=True)
    assert cfg.hoist.drive == "none"

    async def scenario() -> None:
        async with _Served(cfg) as served, Client(served.url, timeout=CLIENT_TIMEOUT_S) as client:
            nodes = await _crane_nodes(client)
            own, di, ch = nodes["own"], nodes["di"], nodes["uris"].index(CRANES_URI)
            active = await nodes["crane"].get_child([f"{ch}:ProtectiveFunctions", f"{own}:TravelLimits",
                                                     f"{di}:ParameterSet", f"{ch}:Active"])
            assert served.crane.daemon.request("enable")["ok"]
            await asyncio.sleep(1.0)
            assert served.crane.daemon.gateway.state is GatewayState.HOLDING and not await active.read_value()
            served.crane.drive.node.plant.model.trolley_position = cfg.limits.travel_max_m + 0.05
            deadline = time.monotonic() + 60
            while not await active.read_value():
                assert time.monotonic() < deadline, "the travel limits' fault did not show"
                await asyncio.sleep(0.1)
            assert "travel limits" in served.crane.daemon.gateway.fault
            spectrum = await nodes["crane"].get_child([f"{own}:Duty", f"{own}:LoadSpectrum"])
            assert await spectrum.read_value() == []
            assert "no hoist drive" in (await spectrum.read_description()).Text
            with pytest.raises(ua.UaError, match="BadNoMatch"):
                await nodes["crane"].get_child([f"{own}:Duty", f"{own}:LoadSpectrumFactor"])

    asyncio.run(scenario())
