"""The viser viewer rendered in a headless Chromium (issue 21: 40 camera frusta drawn as one solid blob, a
view not framed on the cloud): a reconstruct output folder with 40 cameras on a 1 m walk and a wall-and-floor
cloud is served by :class:`ViserViewer` on a free loopback port, Chromium fetches and renders the page
(WebGL on SwiftShader, no GPU) into a PNG, and the test looks at its pixels: the page rendered (the cloud's
green points are there), the orange frusta cover a small part of the window, and the cloud lies left of the
GUI panel. The same scene drawn with the old sizes (frustum a tenth of the camera-to-point distance, lines
0.02 world units) shows the blob the check catches.

Needs ``chromium`` on the PATH (``make install`` installs Debian's package when it can); skips without.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from amb3r.io.ply import write_ply
from amb3r.pipelines.common.viewer import PANEL, SceneSizes
from viewer_scenes import walk

W, H = 1280, 720
GREEN = (30, 200, 60)  # the cloud's colour; the frusta are COLOURS["main"] (orange)
# parts of the window that are not the 3-D scene: viser's "software WebGL" notice (top left, with an orange
# bar) and the axes gizmo (bottom left)
MASKS = ((0, 0, int(0.26 * W), int(0.23 * H)), (0, int(0.86 * H), int(0.07 * W), H))


def _folder(path: Path) -> Path:
    points, poses = walk()
    path.mkdir()
    colours = np.tile(np.array(GREEN, np.uint8), (len(points), 1))
    write_ply(path / "points.ply", points.astype(np.float32), colours)
    frames = [
        {"name": f"{j:06d}.png", "width": 160, "height": 120,
         "intrinsics": [[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]], "camera_to_world": p.tolist()}
        for j, p in enumerate(poses)
    ]  # fmt: skip
    (path / "cameras.json").write_text(json.dumps({"metric": True, "units": "metres", "frames": frames}))
    return path


def _shoot(chromium: str, folder: Path, png: Path, attempts: int = 2, budget_s: float = 150.0) -> np.ndarray:
    """Serve ``folder`` with viser, render it headless, return the screenshot ``(H, W, 3)`` int.

    SwiftShader renders on the CPU: on a loaded 2-core machine one page has taken over 60 s. A browser
    that we had to stop at the deadline is retried once and then skips the test (the machine is too slow
    to say anything); a browser that exits by itself without a screenshot fails it. A screenshot of a page
    whose scene has not arrived yet (no point of the cloud on screen) is retried too."""
    from PIL import Image

    from amb3r.pipelines.reconstruct.viser_viewer import ViserViewer

    for attempt in range(attempts):
        viewer = ViserViewer([folder], port=0)
        timed_out = False
        try:
            # WebGL on SwiftShader (no GPU); the virtual-time budget lets the page connect and draw
            cmd = [chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                   "--enable-unsafe-swiftshader", "--hide-scrollbars",
                   f"--user-data-dir={png.parent / f'prof{attempt}'}", f"--window-size={W},{H}",
                   f"--screenshot={png}", "--virtual-time-budget=10000", viewer.url]  # fmt: skip
            log = png.parent / f"chromium{attempt}.log"
            with log.open("w") as out:  # its own process group, ended with its helpers at the deadline
                proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
                deadline, written = time.monotonic() + budget_s, None
                while proc.poll() is None and time.monotonic() < deadline:
                    if written is None and f"written to file {png}" in log.read_text(errors="replace"):
                        written = time.monotonic()  # the screenshot is on disk: a slow exit is no failure
                        deadline = min(deadline, written + 5)
                    time.sleep(0.1)
                if proc.poll() is None:
                    timed_out = written is None
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
        finally:
            viewer.stop()
        text = log.read_text(errors="replace")
        if f"written to file {png}" in text and png.is_file():
            img = np.asarray(Image.open(png).convert("RGB")).astype(int)
            # a shot taken before the scene arrived (no cloud pixel at all; seen once on a loaded machine)
            # is retried; on the last attempt it is returned, and the caller's checks fail on it
            if _measure(img)["cloud"] > 0 or attempt == attempts - 1:
                return img
            continue
        assert timed_out, f"chromium exited ({proc.returncode}) without a screenshot: {text[-2000:]}"
    pytest.skip(f"chromium wrote no screenshot in {attempts} x {budget_s:.0f} s (machine too slow or loaded)")


def _measure(img: np.ndarray) -> dict[str, float]:
    """Shares of the window: ``frusta`` (orange, pale where thin lines blend into the white background),
    ``cloud`` (green) and ``cloud_left`` (of the green pixels, those left of the panel); ``frusta_box``: the
    orange share of the frusta's bounding box (lines: small; one solid blob: most of it)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    span = r - b
    orange = (span >= 30) & (r - g >= 0.2 * span) & (r - g <= 0.7 * span)  # between red and yellow
    green = (g - r >= 40) & (g - b >= 30)
    for x0, y0, x1, y1 in MASKS:
        orange[y0:y1, x0:x1] = green[y0:y1, x0:x1] = False
    xs = np.nonzero(green)[1]
    left = float((xs < (1 - PANEL) * img.shape[1]).mean()) if len(xs) else 0.0
    oy, ox = np.nonzero(orange)
    box = float(orange[oy.min():oy.max() + 1, ox.min():ox.max() + 1].mean()) if len(oy) else 0.0
    return {"frusta": float(orange.mean()), "frusta_box": box, "cloud": float(green.mean()),
            "cloud_left": left}  # fmt: skip


def test_viser_page_renders_frusta_as_lines_and_the_cloud_left_of_the_panel(tmp_path, monkeypatch):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("chromium not installed (make install adds Debian's package when run as root with apt)")
    pytest.importorskip("viser")
    pytest.importorskip("PIL")
    import amb3r.pipelines.reconstruct.viser_viewer as vv

    folder = _folder(tmp_path / "out")
    (tmp_path / "new").mkdir()
    new = _measure(_shoot(chromium, folder, tmp_path / "new" / "shot.png"))
    print(f"new sizes: {new}")
    assert new["cloud"] > 0.01, new  # the page rendered: the cloud's points are on screen
    assert new["cloud_left"] > 0.97, new  # framed clear of the GUI panel
    # 40 frusta drawn, as lines: a small part of the window and less than half of their bounding box
    assert 0 < new["frusta"] < 0.02 and new["frusta_box"] < 0.5, new

    def old_sizes(points: np.ndarray, centres: np.ndarray) -> SceneSizes:
        """The sizing before issue 21: a tenth of the median camera-to-point distance, lines 0.02."""
        d = float(np.median(np.linalg.norm(points[:2048, None] - centres[None], axis=-1)))
        return SceneSizes(0.1 * d, 0.02, 0.003 * d, 1.0)

    monkeypatch.setattr(vv, "scene_sizes", old_sizes)
    (tmp_path / "old").mkdir()
    old = _measure(_shoot(chromium, folder, tmp_path / "old" / "shot.png"))
    print(f"old sizes: {old}")
    # the blob: the checks above fail on it
    assert old["frusta"] > 0.04 and old["frusta_box"] > 0.7, (old, new)
