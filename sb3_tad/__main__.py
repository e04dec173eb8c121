"""``python -m sb3_tad <command> ...``: a thin dispatcher to the modules' own command lines.

    python -m sb3_tad zoo train --algo tad --env TadCheetahSpeed-v0     (sb3_tad.zoo)
    python -m sb3_tad evaluate --algo tad --env TadCheetahSpeed-v0       (sb3_tad.evaluation)
    python -m sb3_tad harness --env TadCheetahSpeed-v0 --algos tad sac   (sb3_tad.harness)
    python -m sb3_tad plots speed --algo tad --env TadCheetahSpeed-v0    (sb3_tad.plots)
    python -m sb3_tad demo                                               (sb3_tad.demo)
"""

from __future__ import annotations

import importlib
import sys

# command -> module whose main(argv) runs it; imported only when chosen (rl_zoo3 is slow to import).
COMMANDS: dict[str, str] = {
    "zoo": "sb3_tad.zoo",
    "evaluate": "sb3_tad.evaluation",
    "harness": "sb3_tad.harness",
    "plots": "sb3_tad.plots",
    "demo": "sb3_tad.demo",
}


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        raise SystemExit(f"unknown command {command!r}: expected one of {', '.join(COMMANDS)}")
    module = importlib.import_module(COMMANDS[command])
    module.main(rest)


if __name__ == "__main__":
    main()
