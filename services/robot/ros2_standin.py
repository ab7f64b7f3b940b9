"""A stand-in ROS 2 robot on Zenoh: takes Twist on `cmd_vel`, publishes Odometry on `odom`, CDR only.

For tests and demos without a robot: it speaks exactly what a ROS 2 robot's Zenoh side
speaks (CDR encoded with rosbags, on rmw_zenoh or zenoh-bridge-ros2dds keys, with
rmw_zenoh's attachment on every sample) and nothing of overseer's own protocol.  It
integrates the commanded body velocities (first-order lag, command timeout as a robot's
driver has) into a planar pose.  In rmw_zenoh format it drops, as rmw_zenoh does, any
sample without a valid attachment.

    python -m services.robot.ros2_standin --connect tcp/127.0.0.1:7447 --namespace /robot1 \
        [--format rmw_zenoh|bridge] [--domain 0] [--start X,Y,YAW] [--rate 1]
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

from services.common.session import BusOptions, open_session
from services.robot.body_ros2 import Attachment, Ros2Options, decode_twist, encode_odometry
from services.robot.places import parse_xy

ODOM_HZ = 50.0  # in the stand-in's own time
TAU = 0.1  # s, velocity response time constant
CMD_TIMEOUT = 0.5  # s without a Twist: stop


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ros2_standin", description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--format", choices=("rmw_zenoh", "bridge"), default="rmw_zenoh")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", default="")
    ap.add_argument("--cmd-topic", default="cmd_vel")
    ap.add_argument("--odom-topic", default="odom")
    ap.add_argument("--distro", default="jazzy")
    ap.add_argument("--start", default="0,0,0", metavar="X,Y,YAW")
    ap.add_argument("--rate", type=float, default=1.0, help="own time runs this many times faster than wall time")
    args = ap.parse_args(argv)
    opts = Ros2Options(format=args.format, domain=args.domain, namespace=args.namespace, cmd_topic=args.cmd_topic,
                       odom_topic=args.odom_topic, distro=args.distro)
    x, y, yaw = parse_xy(args.start)
    yaw = yaw or 0.0
    state = {"cmd": (0.0, 0.0, 0.0), "cmd_t": -1e9, "got": 0, "dropped": 0}
    lock = threading.Lock()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    t = 0.0

    def on_twist(sample) -> None:
        if opts.format == "rmw_zenoh":
            att = sample.attachment
            try:
                Attachment.parse(att.to_bytes() if att is not None else b"")
            except ValueError:
                state["dropped"] += 1
                return
        try:
            m = decode_twist(sample.payload.to_bytes(), opts.distro)
        except Exception:
            state["dropped"] += 1
            return
        with lock:
            state["cmd"] = (m.linear.x, m.linear.y, m.angular.z)
            state["cmd_t"] = t
            state["got"] += 1

    with open_session(BusOptions(connect=[args.connect])) as session:
        odom_key = opts.odom_key(any_hash=False)
        pub = session.declare_publisher(odom_key)
        sub = session.declare_subscriber(opts.cmd_key(), on_twist)
        attachment = Attachment() if opts.format == "rmw_zenoh" else None
        print(f"ros2 stand-in: Twist <- {opts.cmd_key()}; Odometry -> {odom_key}", flush=True)
        vx = vy = wz = 0.0
        dt = 1.0 / ODOM_HZ
        next_wall = time.monotonic()
        while not stop.is_set():
            with lock:
                cvx, cvy, cwz = state["cmd"] if t - state["cmd_t"] < CMD_TIMEOUT else (0.0, 0.0, 0.0)
            a = dt / (TAU + dt)
            vx, vy, wz = vx + a * (cvx - vx), vy + a * (cvy - vy), wz + a * (cwz - wz)
            c, s = math.cos(yaw), math.sin(yaw)
            x += (c * vx - s * vy) * dt
            y += (s * vx + c * vy) * dt
            yaw = (yaw + wz * dt + math.pi) % (2 * math.pi) - math.pi
            t += dt
            raw = encode_odometry(t, x, y, yaw, vx, wz, distro=opts.distro)
            if attachment is not None:
                pub.put(raw, attachment=attachment.next())
            else:
                pub.put(raw)
            next_wall += dt / args.rate
            pause = next_wall - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            elif pause < -0.5:
                next_wall = time.monotonic()
        sub.undeclare()
        pub.undeclare()
    print(f"ros2 stand-in: {state['got']} Twists taken, {state['dropped']} dropped; final pose "
          f"{x:.3f} {y:.3f} {yaw:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
