"""Builds rally-gym; the metadata is in pyproject.toml.

The one thing done here: rally_gym/game_pb2.py (and its .pyi) is generated from the
repository's protocol definition, ../proto/proto/rally/game/v1/game.proto, with grpcio-tools
(a build requirement) before the package is built, so the Python messages always match the
proto in the same checkout. The generated files are git-ignored and never edited by hand.
Where ../proto is absent (building from an sdist, which ships the generated files), the
already generated files are used as they are.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent / "proto" / "proto"
PROTO_FILE = "rally/game/v1/game.proto"
PACKAGE = HERE / "rally_gym"
GENERATED = ("game_pb2.py", "game_pb2.pyi")


def generate_messages() -> None:
    """Writes rally_gym/game_pb2.py(i) from the proto, or checks they exist without one."""
    proto = PROTO_ROOT / PROTO_FILE
    if not proto.is_file():
        missing = [name for name in GENERATED[:1] if not (PACKAGE / name).is_file()]
        if missing:
            raise RuntimeError(
                f"cannot build rally-gym: neither the protocol definition {proto} nor an "
                f"already generated rally_gym/{missing[0]} is here (build from the rally "
                "repository's python/ folder, or from an sdist that ships the generated file)"
            )
        return
    try:
        from grpc_tools import protoc
    except ImportError as err:
        raise RuntimeError(
            "cannot generate rally_gym/game_pb2.py: grpcio-tools is missing (it is a build "
            "requirement in pyproject.toml; `pip install ./python` installs it in the build "
            "environment; with --no-build-isolation install grpcio-tools first)"
        ) from err
    include = os.path.dirname(protoc.__file__) + "/_proto"
    with tempfile.TemporaryDirectory() as out:
        status = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{PROTO_ROOT}",
                f"-I{include}",
                f"--python_out={out}",
                f"--pyi_out={out}",
                PROTO_FILE,
            ]
        )
        if status != 0:
            raise RuntimeError(f"protoc failed on {proto} (exit status {status})")
        generated = Path(out) / Path(PROTO_FILE).parent
        for name in GENERATED:
            shutil.copyfile(generated / name, PACKAGE / name)


class BuildPyWithMessages(build_py):
    """build_py that first generates the protocol's Python messages."""

    def run(self) -> None:
        generate_messages()
        super().run()


class SdistWithMessages(sdist):
    """An sdist carries the generated messages, since it has no ../proto to build them from."""

    def run(self) -> None:
        generate_messages()
        super().run()


setup(cmdclass={"build_py": BuildPyWithMessages, "sdist": SdistWithMessages})
