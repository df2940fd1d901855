"""Regenerate ``services/common/pb`` from ``proto/`` (``make proto``).

The generated code is committed so that installing aisle needs no protobuf compiler; a test
(``tests/unit/test_proto.py``) regenerates into a temporary folder and fails when the
committed code is stale. Needs the dev extra (grpcio-tools, which ships protoc).
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PROTO_DIR = REPO / "proto"
OUT_DIR = REPO / "services" / "common" / "pb"


def proto_files() -> list[Path]:
    """Every .proto file under proto/, sorted."""
    return sorted(PROTO_DIR.rglob("*.proto"))


def generate(out_dir: Path = OUT_DIR) -> list[Path]:
    """Compile every proto file into ``out_dir`` (Python modules and type stubs)."""
    from grpc_tools import protoc

    out_dir.mkdir(parents=True, exist_ok=True)
    files = [str(p.relative_to(PROTO_DIR)) for p in proto_files()]
    status = protoc.main(
        ["protoc", f"-I{PROTO_DIR}", f"--python_out={out_dir}", f"--pyi_out={out_dir}", *files]
    )
    if status != 0:
        raise RuntimeError(f"protoc failed with status {status}")
    for module in out_dir.rglob("*_pb2.py"):
        package = module.parent
        while package.is_relative_to(out_dir):
            (package / "__init__.py").touch()
            package = package.parent
    return sorted(out_dir.rglob("*_pb2.py*"))


if __name__ == "__main__":
    for path in generate():
        print(f"generated {path.relative_to(REPO)}")
    sys.exit(0)
