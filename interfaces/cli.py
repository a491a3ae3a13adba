"""`rdv`: one command, subcommands plugged in by entry point (see pyproject.toml).

`rdv plant|flight|ground|record|replay|run ...` and `rdv bench NAME [--quick] [--json]`.
The subcommands live in the packages that implement them; this module only dispatches, so
interfaces/ imports none of them.
"""

from __future__ import annotations

import os
import sys
from importlib.metadata import entry_points

from interfaces.config import ConfigError

# Before any subcommand loads numpy: one OpenBLAS thread unless the caller set a number (see
# interfaces.launch.process_env, which does the same for the processes `rdv run` starts).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _group(name: str) -> dict:
    return {ep.name: ep for ep in entry_points(group=name)}


def _usage(commands: dict, benches: dict) -> str:
    return (
        "usage: rdv COMMAND [ARGS]\n\ncommands:\n"
        + "".join(f"  {n}\n" for n in sorted(commands))
        + "  bench NAME [--quick] [--json]   NAME one of: " + ", ".join(sorted(benches)) + "\n"
        + "\n`rdv COMMAND --help` for a command's arguments.\n"
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _group("rdv.commands")
    benches = _group("rdv.benches")
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(commands, benches))
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd == "bench":
            if not rest or rest[0] not in benches:
                print(f"rdv bench: name one of {sorted(benches)}", file=sys.stderr)
                return 2
            return int(benches[rest[0]].load()(rest[1:]) or 0)
        if cmd not in commands:
            print(f"rdv: unknown command {cmd!r}\n\n" + _usage(commands, benches), file=sys.stderr)
            return 2
        return int(commands[cmd].load()(rest) or 0)
    except ConfigError as exc:
        print(f"rdv {cmd}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
