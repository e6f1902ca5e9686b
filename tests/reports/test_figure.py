import numpy as np
from matplotlib.image import imread

from pifuzz_dsl.reports.figure import curves, plot_bugs_vs_pool
from pifuzz_dsl.reports.runs import read_run
from tests.reports.toy_helpers import FIXTURES


def test_curves_share_the_smallest_pool_size_as_grid():
    runs = [read_run(FIXTURES / "unfinished"), read_run(FIXTURES / "finished")]
    by_oracle = {c.oracle: c for c in curves(runs)}
    fsb = by_oracle["failureseedbug"]
    assert fsb.x.tolist() == [0, 1, 2, 3, 4]
    # unfinished: [0,1,1,1,2]; finished: [0,1,1,2,2]
    assert fsb.mean.tolist() == [0, 1, 1, 1.5, 2]
    np.testing.assert_allclose(fsb.std, [0, 0, 0, np.sqrt(0.5), 0])
    assert fsb.runs == 2
    assert by_oracle["mmbug"].mean.tolist() == [0, 0, 0.5, 0.5, 1]


def test_the_png_is_a_real_picture_with_the_oracle_lines(tmp_path, toy_dirs):
    runs = [read_run(d) for d in toy_dirs]
    path = plot_bugs_vs_pool(runs, tmp_path / "fig" / "bugs_vs_pool.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(path)
    height, width = image.shape[:2]
    assert height > 300 and width > 500
    rgb = (image[..., :3] * 255).round().astype(int).reshape(-1, 3)
    colours = {tuple(c) for c in rgb[:: max(1, len(rgb) // 20000)]}
    assert len(colours) > 50, "more than a blank canvas"
    # the failureseedbug line is drawn in its fixed colour (#1f77b4)
    assert np.any(np.all(np.abs(rgb - [0x1F, 0x77, 0xB4]) <= 2, axis=1))
