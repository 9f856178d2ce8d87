import subprocess
import sys

from napari_eht_vp.cli import COMMAND_MODULES, build_parser


def test_every_command_is_registered():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(COMMAND_MODULES) <= set(sub.choices)


def test_version_flag():
    out = subprocess.run([sys.executable, "-m", "napari_eht_vp.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "napari-eht-vp" in out.stdout
