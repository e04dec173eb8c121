"""``python -m sb3_tad <command> ...``: a thin dispatcher to the modules' own command lines.

    python -m sb3_tad zoo train --algo tad --env TadCheetahSpeed-v0     (sb3_tad.experiments.zoo)
    python -m sb3_tad evaluate --algo tad --env TadCheetahSpeed-v0       (sb3_tad.experiments.evaluation)
    python -m sb3_tad grid --env TadCheetahSpeed-v0 --algos tad sac      (sb3_tad.experiments.grid)
    python -m sb3_tad tdr --env-id TadWalkerMix-v0                       (sb3_tad.tdr)
    python -m sb3_tad plots speed --algo tad --env TadCheetahSpeed-v0    (sb3_tad.experiments.plots)
    python -m sb3_tad demo                                               (sb3_tad.experiments.demo)
"""

from __future__ import annotations

import importlib
import sys

# command -> module whose main(argv) runs it; imported only when chosen (rl_zoo3 is slow to import).
COMMANDS: dict[str, str] = {
    "zoo": "sb3_tad.experiments.zoo",
    "evaluate": "sb3_tad.experiments.evaluation",
    "grid": "sb3_tad.experiments.grid",
    "tdr": "sb3_tad.tdr.__main__",
    "plots": "sb3_tad.experiments.plots",
    "demo": "sb3_tad.experiments.demo",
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
