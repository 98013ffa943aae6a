"""MAVSDK-Python flies `ldvrl-bench sim serve`: its unmodified offboard velocity pattern, over real UDP on 127.0.0.1.

The pattern of MAVSDK's ``examples/offboard_velocity_body.py``: one set-point, ``offboard.start()``, set-points
streamed at 20 Hz, ``offboard.stop()``. Skipped where the optional client (``pip install 'ldvrl-bench[mavsdk]'``)
is absent. Bounded: every wait has a timeout, the served world runs one episode and is stopped over its
control channel.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is an optional client: pip install 'ldvrl-bench[mavsdk]'")
pytest.importorskip("zmq", reason="sim serve's camera needs pyzmq: pip install 'ldvrl-bench[zmq]'")

from mavsdk import System  # noqa: E402
from mavsdk.offboard import VelocityBodyYawspeed, VelocityNedYaw  # noqa: E402
from mavsdk.telemetry import FlightMode  # noqa: E402

from ldvrl_runtime.io.zmq_camera import control_request  # noqa: E402


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def first(stream, timeout: float = 10.0):
    async def get():
        async for v in stream:
            return v
    return await asyncio.wait_for(get(), timeout)


async def until_mode(drone, mode, timeout: float = 10.0) -> bool:
    async def wait():
        async for m in drone.telemetry.flight_mode():
            if m == mode:
                return True
    try:
        return await asyncio.wait_for(wait(), timeout)
    except asyncio.TimeoutError:
        return False


async def stream_for(drone, seconds: float, send) -> None:
    """Set-points at 20 Hz for ``seconds`` (MAVSDK's examples sleep between set-points the same way)."""
    for _ in range(round(seconds * 20)):
        await send()
        await asyncio.sleep(0.05)


async def offboard_pattern(udp_port: int, grpc_port: int) -> dict:
    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
    async def connected():
        async for s in drone.core.connection_state():
            if s.is_connected:
                return
    await asyncio.wait_for(connected(), 30.0)
    out: dict = {"mode_before": await first(drone.telemetry.flight_mode())}
    await asyncio.sleep(1.0)  # the telemetry of the held start pose
    # MAVSDK's example, unmodified: ONE set-point, then start()
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    await drone.offboard.start()  # raises OffboardError when the vehicle denies it
    out["offboard_after_start"] = await until_mode(drone, FlightMode.OFFBOARD)
    p0 = await first(drone.telemetry.position_velocity_ned())
    yaw = math.radians((await first(drone.telemetry.attitude_euler())).yaw_deg)
    # forward 1 m/s and up 0.5 m/s in the body frame (body z is down) for 3 s
    await stream_for(drone, 3.0, lambda: drone.offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, -0.5, 0.0)))
    p1 = await first(drone.telemetry.position_velocity_ned())
    dn, de = p1.position.north_m - p0.position.north_m, p1.position.east_m - p0.position.east_m
    out["body_forward_m"] = dn * math.cos(yaw) + de * math.sin(yaw)
    out["body_right_m"] = -dn * math.sin(yaw) + de * math.cos(yaw)
    out["body_up_m"] = p0.position.down_m - p1.position.down_m
    # then east 1 m/s in the local NED frame, holding the heading
    yaw_deg = (await first(drone.telemetry.attitude_euler())).yaw_deg
    await stream_for(drone, 3.0, lambda: drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, yaw_deg)))
    p2 = await first(drone.telemetry.position_velocity_ned())
    out["ned_east_m"] = p2.position.east_m - p1.position.east_m
    out["ned_velocity"] = (p2.velocity.north_m_s, p2.velocity.east_m_s, p2.velocity.down_m_s)
    await drone.offboard.stop()
    out["hold_after_stop"] = await until_mode(drone, FlightMode.HOLD)
    home = await first(drone.telemetry.home())
    out["home"] = (home.latitude_deg, home.longitude_deg)
    return out


def test_mavsdk_offboard_velocity_pattern_flies_the_served_vehicle(tmp_path: Path):
    udp, grpc = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    camera, control = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_STREAM)
    out = tmp_path / "serve.json"
    cmd = [sys.executable, "-c", "from ldvrl_bench.cli import main; main()", "sim", "serve",
           "--mavlink", f"udpout:127.0.0.1:{udp}", "--camera", f"tcp://127.0.0.1:{camera}",
           "--control", f"tcp://127.0.0.1:{control}", "--episodes", "1", "--offboard-wait", "60",
           "--env-set", "n_obstacles=0", "--env-set", "lost_after_steps=400", "--env-set", "max_steps=400",
           "--env-set", "success_steps=400", "--out", str(out)]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        result = asyncio.run(asyncio.wait_for(offboard_pattern(udp, grpc), 90.0))
        ctl = f"tcp://127.0.0.1:{control}"
        control_request(ctl, {"op": "stop"})
        control_request(ctl, {"op": "reset"})  # end the running episode: the server writes --out and exits
        server.wait(timeout=30)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(timeout=10)
    assert server.returncode == 0, server.stderr.read()
    assert result["mode_before"] == FlightMode.HOLD  # AUTO.LOITER
    assert result["offboard_after_start"] is True
    assert result["body_forward_m"] > 1.5 and abs(result["body_right_m"]) < 0.2  # ~2.3 m after the lag
    assert result["body_up_m"] > 0.7
    # east 1 m/s; the north velocity of the forward leg has decayed (first-order lag, tau 0.7 s)
    vn, ve, vd = result["ned_velocity"]
    assert result["ned_east_m"] > 1.5 and ve > 0.8 and abs(vn) < 0.15 and abs(vd) < 0.15
    assert result["hold_after_stop"] is True
    assert result["home"] == (pytest.approx(47.397742), pytest.approx(8.545594))
    record = json.loads(out.read_text())
    if os.environ.get("LDVRL_MAVSDK_RECORD"):  # the result file docs/flight.md cites
        from ldvrl_runtime.fileio import write_json_atomic
        record["results"]["mavsdk"] = {"version": getattr(mavsdk, "__version__", None),
                                       **{k: str(v) if isinstance(v, FlightMode) else v for k, v in result.items()}}
        record["command"] = "LDVRL_MAVSDK_RECORD=FILE python -m pytest tests/sim/test_sim_serve_mavsdk.py"
        write_json_atomic(os.environ["LDVRL_MAVSDK_RECORD"], record)
    vehicle = record["results"]["source"]["vehicle"]
    assert vehicle["unsupported_command_ids"] == [], vehicle["commands_answered"]
    assert vehicle["counts"]["offboard_rejected"] == 0 and vehicle["counts"]["offboard_entered"] == 1
    assert vehicle["counts"]["ignored_mask"] == 0 and vehicle["counts"]["setpoints_local_ned"] > 0
    modes = [m["mode"] for m in vehicle["mode_log"]]
    assert modes[:3] == ["AUTO.LOITER", "OFFBOARD", "AUTO.LOITER"]
