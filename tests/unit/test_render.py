"""Rendering writes readable PNGs for the default layout and for imported maps."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib.image import imread

from services.common.importers import import_movingai
from services.common.layout import default_layout
from services.common.render import render_layout

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

SMALL_MAP = """\
type octile
height 9
width 20
map
TTTTTTTTTTTTTTTTTTTT
T..................T
T.......TTTT.......T
T..................T
T.......TTTT.......T
T..................T
T.......TTTT.......T
T..................T
TTTTTTTTTTTTTTTTTTTT
"""


def test_render_default(tmp_path: Path) -> None:
    out = render_layout(default_layout(), tmp_path / "default.png")
    assert out == tmp_path / "default.png"
    assert out.read_bytes().startswith(PNG_MAGIC)
    image = imread(out)
    height, width = image.shape[:2]
    assert width >= 900 and height >= 600
    assert image[..., :3].std() > 0.1  # not a blank canvas
    assert plt.get_fignums() == []  # the figure is closed


def test_render_imported_map_with_title(tmp_path: Path) -> None:
    path = tmp_path / "small.map"
    path.write_text(SMALL_MAP)
    layout = import_movingai(path, stations=2, queue_length=3, chargers=5)
    out = render_layout(layout, str(tmp_path / "small.png"), title="small imported map")
    assert out.stat().st_size > 5_000
    assert out.read_bytes().startswith(PNG_MAGIC)


def test_render_scales_with_map_size(tmp_path: Path) -> None:
    small = imread(render_layout(default_layout(), tmp_path / "a.png"))
    path = tmp_path / "wide.map"
    rows = ["T" * 120] + ["T" + "." * 118 + "T"] * 8 + ["T" * 120]
    path.write_text("type octile\nheight 10\nwidth 120\nmap\n" + "\n".join(rows) + "\n")
    wide = imread(render_layout(import_movingai(path, stations=1, chargers=4), tmp_path / "b.png"))
    assert wide.shape[1] > small.shape[1]  # wider maps get wider figures
    assert wide.shape[1] / wide.shape[0] > 2  # and keep their aspect
