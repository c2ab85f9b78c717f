"""Serve Gymnasium's CarRacing-v3 over rally.game.v1, for `rally train --game ADDR --reward game`.

    pip install "./python" "gymnasium[box2d]"
    python python/examples/carracing_serve.py --listen 127.0.0.1:7101
    rally train --game 127.0.0.1:7101 --reward game --minutes 30

The default is CarRacing's continuous controls ([steer, gas, brake], steer positive = right),
to which rally_gym.serve maps the 32 classes (rally's steering negated, the hand brake
braking). With --discrete the env's Discrete(5) actions are used instead, through the table of
discrete_table(). Other arguments go on to rally_gym.serve (e.g. --max-connections 8).

The same, without this file:
    python -m rally_gym.serve --env CarRacing-v3 --env-kwargs '{"continuous": true}' --listen 127.0.0.1:7101
"""

from __future__ import annotations

import argparse
import json
import sys

from rally_gym import serve
from rally_gym.controls import ACTION_CLASSES

# CarRacing-v3's discrete actions (gymnasium/envs/box2d/car_racing.py).
NOTHING, STEER_RIGHT, STEER_LEFT, GAS, BRAKE = range(5)


def discrete_table() -> list[int]:
    """One CarRacing action per rally class: any brake or hand brake brakes, else any steering
    steers (rally's positive steering is left), else any gas accelerates, else nothing."""
    table = []
    for c in ACTION_CLASSES:
        if c.brake > 0 or c.hand_brake > 0:
            table.append(BRAKE)
        elif c.steering > 0:
            table.append(STEER_LEFT)
        elif c.steering < 0:
            table.append(STEER_RIGHT)
        elif c.gas > 0:
            table.append(GAS)
        else:
            table.append(NOTHING)
    return table


def server_argv(argv: list[str]) -> list[str]:
    """The rally_gym.serve command line for CarRacing-v3, with `argv`'s other arguments."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--discrete", action="store_true", help="use CarRacing's Discrete(5) actions")
    parser.add_argument("--listen", default="127.0.0.1:7101", help="HOST:PORT (default 127.0.0.1:7101)")
    args, rest = parser.parse_known_args(argv)
    command = ["--env", "CarRacing-v3", "--listen", args.listen]
    command += ["--env-kwargs", json.dumps({"continuous": not args.discrete})]
    if args.discrete:
        command += ["--action-table", json.dumps(discrete_table())]
    return command + rest


if __name__ == "__main__":
    sys.exit(serve.main(server_argv(sys.argv[1:])))
