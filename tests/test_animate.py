"""``refdem animate TRAJ.h5 -o movie.mp4|gif`` (matplotlib; MP4 needs an ffmpeg)."""

import pytest

from refdem.analysis import animate
from refdem.cli.main import main
from tools_scenes import small_walls_trajectory

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return small_walls_trajectory(tmp_path_factory.mktemp("small"))


def _gif_frames(path):
    from PIL import Image

    with Image.open(path) as image:
        return image.n_frames


@pytest.mark.parametrize("color", ["z", "fragile", "cascade", "speed"])
def test_gif_of_each_field(small, tmp_path, color, capsys):
    out = tmp_path / f"{color}.gif"
    assert main(["animate", str(small), "-o", str(out), "--color", color, "--frames", "3", "--dpi", "40"]) == 0
    assert _gif_frames(out) == 3
    captured = capsys.readouterr()
    assert f"colour {color}" in captured.out and "3/3 frames" in captured.err     # the progress bar


def test_subsample_keeps_first_and_last():
    assert animate.subsample(5, 10).tolist() == [0, 1, 2, 3, 4]
    picked = animate.subsample(1000, 7)
    assert picked[0] == 0 and picked[-1] == 999 and len(picked) == 7


@pytest.mark.skipif(animate.ffmpeg_path() is None, reason="no ffmpeg (pip install 'refdem[video]')")
def test_mp4(small, tmp_path):
    out = tmp_path / "movie.mp4"
    assert main(["animate", str(small), "-o", str(out), "--frames", "4", "--dpi", "40", "--quiet"]) == 0
    assert out.stat().st_size > 1000 and out.read_bytes()[4:8] == b"ftyp"


def test_mp4_without_an_encoder_falls_back_to_gif(small, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(animate, "ffmpeg_path", lambda: None)
    assert main(["animate", str(small), "-o", str(tmp_path / "movie.mp4"), "--frames", "2", "--dpi", "40",
                 "--quiet"]) == 0
    assert (tmp_path / "movie.gif").exists() and not (tmp_path / "movie.mp4").exists()
    assert "no ffmpeg" in capsys.readouterr().err


def test_bad_input(small, tmp_path, capsys):
    assert main(["animate", str(small), "-o", str(tmp_path / "m.avi")]) == 2
    assert "must end in .mp4 or .gif" in capsys.readouterr().err
    assert main(["animate", str(small), "-o", str(small)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["animate", str(small), "-o", str(tmp_path / "m.gif"), "--color", "fragile", "--seed", "99999"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["animate", str(small), "-o", str(tmp_path / "m.gif"), "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err
