"""Child process of the signal test: the sink's ``with`` block as ``ldvrl-run`` runs it, until a signal.

``python mavlink_child.py CONNECTION``: opens the sink inside ``sigterm_as_exit`` (SIGTERM -> exit 143),
streams MoveForward with frames every 20 ms, prints "streaming"; Ctrl-C (SIGINT) exits 130 as the CLI does.
"""

from __future__ import annotations

import sys
import time

from ldvrl_runtime.actions import Action, ActionSpeeds
from ldvrl_runtime.io.mavlink import MavlinkSink, sigterm_as_exit
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions


def main(connection: str) -> None:
    speeds = ActionSpeeds()
    with sigterm_as_exit():
        sink = MavlinkSink(MavlinkOptions(connection, rate_hz=50.0), speeds)
        with sink:
            print("streaming", flush=True)
            t = 0.0
            while True:
                t += 0.02
                sink.tick(t)
                sink.send(speeds.command(int(Action.MOVE_FORWARD)), t, int(Action.MOVE_FORWARD))
                time.sleep(0.02)


if __name__ == "__main__":
    import signal

    # A process started in the background by a non-interactive shell (CI scripts, `cmd &`) inherits SIGINT as
    # ignored, and Python then installs no KeyboardInterrupt handler: restore it, so Ctrl-C is what the test sends.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        main(sys.argv[1])
    except KeyboardInterrupt:
        sys.exit(130)
