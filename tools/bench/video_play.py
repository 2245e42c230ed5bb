"""Do the kept videos play in a browser? Each one in headless Chromium (prints; no pass/fail).

    python -m tools.bench.video_play DIR_OR_MP4 ... [--chromium /usr/bin/chromium]

Serves the videos on 127.0.0.1 and opens a page per video in headless Chromium (Debian's
``chromium`` package: ``apt-get install chromium``): a ``<video>`` element loads it, and
the page reports its duration and the mean grey level of its first decoded frame drawn on
a canvas, or the media error. Without Chromium it says so and decodes with PyAV instead.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import re
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

PAGE = """<!doctype html><html><body><video id="v" src="{name}" muted playsinline></video><canvas id="c"></canvas>
<pre id="out">no event</pre><script>
const v = document.getElementById('v'), out = document.getElementById('out');
v.addEventListener('error', () => {{ out.textContent = 'ERROR ' + (v.error && v.error.code) + ' ' + (v.error && v.error.message); }});
v.addEventListener('loadeddata', () => {{
  const c = document.getElementById('c'); c.width = v.videoWidth; c.height = v.videoHeight;
  const g = c.getContext('2d'); g.drawImage(v, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data; let s = 0;
  for (let i = 0; i < d.length; i += 4) s += d[i] + d[i + 1] + d[i + 2];
  out.textContent = 'PLAYS duration=' + v.duration.toFixed(2) + ' s, ' + v.videoWidth + 'x' + v.videoHeight +
                    ', first frame mean grey ' + (s / (d.length / 4) / 3).toFixed(1);
}});
</script></body></html>"""
#: Chromium's flags for a closed machine (docs of this workplace: no background networking).
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--autoplay-policy=no-user-gesture-required", "--virtual-time-budget=5000", "--dump-dom")
TIMEOUT_S = 60


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # the figures are the output
        pass


def _videos(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(p.glob("*.mp4")) if p.is_dir() else [p]
    return out


def _pyav(video: Path) -> str:
    try:
        import av
    except ImportError:
        return "neither Chromium nor PyAV here: not checked"
    with av.open(str(video)) as c:
        s = c.streams.video[0]
        n = sum(1 for _ in c.decode(s))
        return f"PyAV decodes {n} frames of {s.codec_context.name} (Chromium not installed)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.video_play", description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="MP4 files, or folders of them (a campaign's --record folder)")
    ap.add_argument("--chromium", default=shutil.which("chromium") or shutil.which("chromium-browser"),
                    help="the Chromium binary (default: chromium on PATH)")
    args = ap.parse_args(argv)
    videos = _videos(args.paths)
    if not args.chromium:
        for v in videos:
            print(f"{v}: {_pyav(v)}")
        return 0
    with tempfile.TemporaryDirectory(prefix="rvm2-play-") as tmp:
        root = Path(tmp)
        for k, v in enumerate(videos):
            (root / f"v{k}.mp4").symlink_to(v.resolve())
            (root / f"v{k}.html").write_text(PAGE.format(name=f"v{k}.mp4"), encoding="utf-8")
        handler = functools.partial(_Quiet, directory=str(root))
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            for k, v in enumerate(videos):
                cmd = [args.chromium, *CHROMIUM_FLAGS, f"--user-data-dir={root / 'profile'}",
                       f"http://127.0.0.1:{server.server_address[1]}/v{k}.html"]
                dom = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S).stdout
                m = re.search(r'<pre id="out">([^<]*)', dom)
                print(f"{v}: {m.group(1) if m else 'no page output'}")
        finally:
            server.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
