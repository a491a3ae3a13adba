"""Regenerate the protobuf Python modules beside their .proto files (needs the dev extra grpcio-tools).

    python -m interfaces.proto.generate          # write *_pb2.py
    python -m interfaces.proto.generate --check  # exit 1 if a committed *_pb2.py is stale
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def generate(out_dir: Path) -> list[Path]:
    import grpc_tools
    from grpc_tools import protoc

    include = Path(grpc_tools.__file__).parent / "_proto"
    protos = sorted((REPO / "interfaces" / "proto").glob("v*/*.proto"))
    rel = [str(p.relative_to(REPO)) for p in protos]
    rc = protoc.main(["protoc", f"-I{REPO}", f"-I{include}", f"--python_out={out_dir}", *rel])
    if rc != 0:
        raise RuntimeError(f"protoc failed with exit code {rc}")
    return [out_dir / r.replace(".proto", "_pb2.py") for r in rel]


def main(argv: list[str]) -> int:
    if "--check" in argv:
        with tempfile.TemporaryDirectory() as tmp:
            stale = []
            for gen in generate(Path(tmp)):
                committed = REPO / gen.relative_to(tmp)
                if not committed.exists() or committed.read_bytes() != gen.read_bytes():
                    stale.append(str(committed.relative_to(REPO)))
            if stale:
                print("stale generated files:", ", ".join(stale))
                return 1
            return 0
    for p in generate(REPO):
        print("wrote", p.relative_to(REPO))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
