"""A second OS process for bus tests: publishes, answers queries, holds a liveliness token."""

import sys
import time

from schemas import ControllerStatus, JointCommand, ServoGoal
from services.bus import Bus, BusSettings


def main() -> None:
    port, rig = int(sys.argv[1]), sys.argv[2]
    with Bus(BusSettings.loopback(port, rig=rig), service="peer") as bus:
        bus.queryable(f"eyehand/{rig}/controller/goal", ServoGoal, lambda g: ControllerStatus(phase="idle", message=g.action))
        bus.declare_alive("p1")
        pub = bus.publisher(f"eyehand/{rig}/robot/arm/command")
        print("ready", flush=True)
        sys.stdin.readline()  # the test says go
        end = time.monotonic() + 30
        while not pub._pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)  # the test's subscription has not reached us yet
        for i in range(20):
            pub.put(JointCommand(session="test", robot="arm", q=[0.1 * i, 0.0]))
            pub.put_bytes(b"\xc1 not msgpack")
            time.sleep(0.005)
        print("sent", flush=True)
        sys.stdin.readline()  # the test says stop (or kills us)


if __name__ == "__main__":
    main()
