"""Regenerate ``docs/images/report_top.png``: the report of ``make demo`` as headless Chromium
shows it at a laptop's width: the page as it opens (title, warnings, accuracy against cost), then
the error against lookahead, with the verdict between them cut out and named on a band.

Run by hand from the repository root when the report's look changes::

    .venv/bin/python docs/images/make_screenshot.py                 # runs `teleop-intent run` (~4 min)
    .venv/bin/python docs/images/make_screenshot.py --report DIR    # an existing report folder
    .venv/bin/python docs/images/make_screenshot.py --figures /tmp/figs   # also each figure alone

The page is laid out twice at the same width: once with a small script added that writes where
each section lies (``--dump-dom``), once as it is, for the picture (``--screenshot``); the
sections between the two figures are cut out and named on a band where they were, so the
picture never passes for the whole page. Needs Chromium (``chromium``
on Debian) and Pillow.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

#: Where the script added to the page writes the boxes (page coordinates, CSS px) of the header,
#: of every section of ``main`` and of the figures' images.
GEOMETRY_JS = """
<script>
window.addEventListener("load", () => {
  const box = (e) => { const r = e.getBoundingClientRect();
                       return [r.left + scrollX, r.top + scrollY, r.width, r.height]; };
  const out = { header: box(document.querySelector("header")), sections: [], images: {} };
  for (const s of document.querySelectorAll("main > section")) {
    const h = s.querySelector("h2");
    out.sections.push({ id: s.id, title: h ? h.textContent : s.id, box: box(s) });
    const img = s.querySelector("figure img");
    if (img) out.images[s.id] = box(img);
  }
  const pre = document.createElement("pre");
  pre.id = "geometry"; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def chromium(args: list[str], width: int, height: int) -> subprocess.CompletedProcess:
    """Run headless Chromium once, in a profile of its own, with no network or updates."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        sys.exit("make_screenshot: no chromium on PATH (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",  # a scrollbar would narrow the page in one run and not the other
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            *args,
        ]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True)


def geometry(index: Path, width: int, height: int) -> dict:
    """The boxes of the page's parts, laid out at ``width`` (see ``GEOMETRY_JS``)."""
    html = index.read_text(encoding="utf-8").replace("</body>", GEOMETRY_JS + "</body>")
    with tempfile.TemporaryDirectory() as tmp:  # the page holds its images: it lays out anywhere
        probe = Path(tmp) / "probe.html"
        probe.write_text(html, encoding="utf-8")
        dom = chromium(["--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], width, height).stdout
    found = re.search(r'<pre id="geometry">(.*?)</pre>', dom, re.S)
    if not found:
        sys.exit("make_screenshot: the page did not report its layout")
    return json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def band(width: int, text: str) -> Image.Image:
    """A thin grey band that names the sections cut out of the picture."""
    from matplotlib import font_manager  # its DejaVu Sans is there wherever the report is made

    font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 15)
    im = Image.new("RGB", (width, 34), (238, 242, 247))
    draw = ImageDraw.Draw(im)
    w = draw.textlength(text, font=font)
    draw.text(((width - w) / 2, 8), text, fill=(91, 102, 118), font=font)
    return im


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--report", type=Path, help="a report folder (default: a fresh `teleop-intent run`)")
    ap.add_argument("--width", type=int, default=1440, help="window width in px (default 1440, a laptop's)")
    ap.add_argument("--out", type=Path, default=HERE / "report_top.png", help="the picture (default %(default)s)")
    ap.add_argument("--figures", type=Path, help="also write each top figure, as the page shows it, to this folder")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        report = args.report
        if report is None:
            report = Path(tmp) / "report"
            exe = ROOT / ".venv" / "bin" / "teleop-intent"
            cmd = [str(exe if exe.exists() else "teleop-intent"), "run", "--out", str(report), "--quiet"]
            subprocess.run(cmd, check=True)  # what `make demo` runs
        index = report / "index.html"
        geo = geometry(index, args.width, 2000)
        ids = [s["id"] for s in geo["sections"]]
        if "cost" not in ids or "ablation" not in ids:
            sys.exit(f"make_screenshot: {index} has no accuracy-against-cost or error-against-lookahead figure")
        by_id = {s["id"]: s for s in geo["sections"]}
        bottom = by_id["ablation"]["box"][1] + by_id["ablation"]["box"][3]
        shot = Path(tmp) / "page.png"
        chromium([f"--screenshot={shot}", index.as_uri()], args.width, int(bottom) + 40)
        page = Image.open(shot).convert("RGB")

        # the page as it opens (title, warnings, accuracy against cost), then error against
        # lookahead; what lies between the two figures (the verdict) is cut and named on a band
        cost_box, abl_box = by_id["cost"]["box"], by_id["ablation"]["box"]
        parts = [page.crop((0, 0, page.width, int(cost_box[1] + cost_box[3]) + 16))]
        between = [s["title"] for s in geo["sections"][ids.index("cost") + 1 : ids.index("ablation")]]
        if between:
            parts.append(band(page.width, f"⋯  {', '.join(between)}: cut from this picture  ⋯"))
        parts.append(page.crop((0, int(abl_box[1]) - 12, page.width, int(bottom) + 16)))
        out = Image.new("RGB", (page.width, sum(p.height for p in parts)), (251, 252, 253))
        y = 0
        for p in parts:
            out.paste(p, (0, y))
            y += p.height
        # full colour (a 256-colour palette merged the models' colours); about 270 kB at 1440 px
        out.save(args.out, optimize=True)
        print(f"{args.out}: {out.width}x{out.height} px, {args.out.stat().st_size / 1024:.0f} kB")

        if args.figures:
            args.figures.mkdir(parents=True, exist_ok=True)
            for sid, name in (("cost", "accuracy_vs_cost"), ("ablation", "error_vs_lookahead")):
                x, y0, w, h = geo["images"][sid]
                crop = page.crop((int(x), int(y0), int(x + w), int(y0 + h)))
                crop.save(args.figures / f"{name}_in_browser.png", optimize=True)
                print(f"{args.figures / (name + '_in_browser.png')}: {crop.width}x{crop.height} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
