"""A client process for the TLS/ACL tests: joins the router with a profile (its certificate = its identity)
and publishes joint commands and controller statuses tagged with its name."""

import sys
import time

from schemas import ControllerStatus, JointCommand
from services.bus import Bus, BusSettings


def main() -> None:
    profile, endpoint, name, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    with Bus(BusSettings(profile=profile, connect=[endpoint], rig="sec"), service="pub") as bus:
        cmd = bus.publisher("eyehand/sec/robot/arm/command")
        status = bus.publisher("eyehand/sec/controller/status")
        end = time.monotonic() + 10
        while not status._pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)  # wait until the test's subscription has reached us through the router
        for i in range(n):
            cmd.put(JointCommand(session="test", robot=name, q=[0.1 * i]))
            status.put(ControllerStatus(phase="idle", message=name))
            time.sleep(0.005)
        time.sleep(0.2)  # let the last samples leave before the session closes
        print("sent", flush=True)


if __name__ == "__main__":
    main()
