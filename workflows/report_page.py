"""A vocabulary as a static HTML page (``pdbv report``): its primitives with their
exemplars and samples played as skeletons on a canvas, the transitions, the meta levels,
and the evaluation where one was run. No server: ``index.html`` and its pictures in one
folder, the skeletons' joint positions embedded in the page.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from pdbv.catalog import Catalog, NotFoundError

from .vocab import VocabularyRef


def _clip(label: str, kind: str, motion, max_frames: int) -> dict:
    """A motion as the page plays it: joint positions in millimetres (Y up), at most
    ``max_frames`` frames (every k-th, the rate divided by k)."""
    positions = motion.joint_positions()
    step = max(1, math.ceil(len(positions) / max_frames))
    # Each clip where it starts, over the origin: exemplars come from all over the room.
    positions = positions[::step] - positions[0, 0] * np.array([1.0, 0.0, 1.0])
    return {"label": label, "kind": kind, "fps": round(motion.frame_rate / step, 3),
            "frames": np.round(positions * 1000).astype(int).reshape(len(positions), -1).tolist()}


def vocabulary_page_data(cat: Catalog, dataset: str, name: str = "vocabulary", exemplars: int = 4,
                         samples: int = 2, max_frames: int = 60) -> dict:
    """Everything :func:`vocabulary_page` shows, as plain data: the vocabulary's tables
    (rows as dicts), per primitive up to ``exemplars`` exemplars and ``samples`` sampled
    trajectories as clips, the skeleton's parents, and the pictures' PNG bytes."""
    vocab = VocabularyRef(cat, dataset, name)
    primitives = vocab.primitives().to_pylist()
    clips, parents = {}, None
    for row in primitives:
        p = int(row["primitive"])
        shown = vocab.exemplar_motions(p)
        items = [_clip(f"exemplar: {ex['clip']} frames {ex['start']}-{ex['end']}", "exemplar", motion, max_frames)
                 for ex, motion in shown[:exemplars]]
        items += [_clip(f"sample {k + 1}", "sample", motion, max_frames)
                  for k, motion in enumerate(vocab.sample_motions(p, shown, samples))]
        clips[p] = items
        if parents is None:
            parents = [int(j) for j in shown[0][1].skeleton.parents]
    pictures = {"vocabulary": cat.get_bytes(f"{dataset}/{name}.report")}
    evaluation = None
    try:
        evaluation = cat.read_table(f"{dataset}/evaluation.scores").to_pylist()
        pictures["evaluation"] = cat.get_bytes(f"{dataset}/evaluation.report")
    except NotFoundError:
        pass
    return {"dataset": dataset, "name": name, "version": vocab.primitives_artifact.version,
            "metadata": vocab.metadata, "primitives": primitives, "transitions": vocab.transitions().to_pylist(),
            "meta_levels": vocab.table("meta_levels").to_pylist(), "evaluation": evaluation,
            "clips": clips, "parents": parents or [], "pictures": pictures}


def _cell(value) -> str:
    """A table cell: numbers right-aligned (floats to 3 significant digits), text left."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"<td>{html.escape('' if value is None else str(value))}</td>"
    return f'<td class="n">{value:.3g}</td>' if isinstance(value, float) else f'<td class="n">{value}</td>'


def _table(rows: list[dict], columns: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_cell(r.get(c)) for c in columns) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _transition_matrix(transitions: list[dict], ids: list[int]) -> str:
    """Level-1 transitions as a matrix, each cell shaded by its probability."""
    probability = {(int(t["from_primitive"]), int(t["to_primitive"])): float(t["probability"])
                   for t in transitions if int(t["level"]) == 1}
    head = "<th>from \\ to</th>" + "".join(f"<th>{i}</th>" for i in ids)
    rows = []
    for a in ids:
        cells = []
        for b in ids:
            p = probability.get((a, b), 0.0)
            text = f"{p:.2f}" if p else ""
            cells.append(f'<td class="p" style="background: rgba(40, 90, 200, {p:.3f})" title="{a} -> {b}: {p:.3f}">'
                         f"{text}</td>")
        rows.append(f"<tr><th>{a}</th>{''.join(cells)}</tr>")
    return f'<table class="matrix"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'


def _meta_levels(meta: list[dict]) -> str:
    out = []
    for level in sorted({int(r["level"]) for r in meta}):
        rows = [r for r in meta if int(r["level"]) == level]
        behaviours = sorted({int(r["behavior"]) for r in rows})
        items = "".join(
            f"<li>behaviour {b}: primitives "
            + ", ".join(f"{int(r['primitive'])} ({float(r['initial_probability']):.2f})"
                        for r in rows if int(r["behavior"]) == b) + "</li>" for b in behaviours)
        out.append(f"<h3>meta level {level}: {len(behaviours)} behaviour(s)</h3><ul>{items}</ul>")
    return "".join(out) or "<p>No meta levels.</p>"


_STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0; } th, td { border: 1px solid #ddd; padding: 2px 6px; }
th { background: #f3f3f3; } td.n, .matrix td { text-align: right; } .matrix td.p { min-width: 2.2em; }
.cards { display: flex; flex-wrap: wrap; gap: 12px; }
.card { border: 1px solid #ccc; border-radius: 6px; padding: 8px; width: 240px; }
.card h3 { margin: 0 0 4px; font-size: 1.05em; } .card canvas { background: #fafafa; border: 1px solid #eee; }
.card .now { font-size: .85em; color: #555; min-height: 2.6em; } img { max-width: 100%; border: 1px solid #eee; }
.legend span { display: inline-block; margin-right: 1em; } .sw { width: 1em; height: .6em; display: inline-block; }
"""

# Each canvas plays its primitive's clips one after another, looping: exemplars in dark
# grey, samples in orange, seen from the front-left (orthographic, Y up), scaled to the
# clips' extent.
_SCRIPT = """
(function () {
  const data = JSON.parse(document.getElementById("pdbv-clips").textContent);
  const parents = data.parents, colours = {exemplar: "#333", sample: "#d9730d"};
  let drawn = 0;
  function project(f, j, c, s) { return [f[3 * j] * c + f[3 * j + 2] * s, f[3 * j + 1]]; }
  document.querySelectorAll("canvas[data-primitive]").forEach(function (canvas) {
    const clips = data.clips[canvas.dataset.primitive], ctx = canvas.getContext("2d");
    const now = canvas.parentElement.querySelector(".now");
    const c = Math.cos(0.5), s = Math.sin(0.5);
    let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    clips.forEach(function (clip) { clip.frames.forEach(function (f) {
      for (let j = 0; j < parents.length; j++) {
        const p = project(f, j, c, s);
        lo = [Math.min(lo[0], p[0]), Math.min(lo[1], p[1])]; hi = [Math.max(hi[0], p[0]), Math.max(hi[1], p[1])];
      }
    }); });
    const scale = 0.9 * Math.min(canvas.width / (hi[0] - lo[0] || 1), canvas.height / (hi[1] - lo[1] || 1));
    const ox = (canvas.width - scale * (hi[0] - lo[0])) / 2, oy = (canvas.height - scale * (hi[1] - lo[1])) / 2;
    let k = 0, frame = 0, last = 0;
    function draw(t) {
      const clip = clips[k];
      if (t - last >= 1000 / clip.fps) {
        last = t;
        const f = clip.frames[frame];
        ctx.clearRect(0, 0, canvas.width, canvas.height);
        ctx.strokeStyle = colours[clip.kind]; ctx.lineWidth = 2; ctx.beginPath();
        for (let j = 0; j < parents.length; j++) {
          if (parents[j] < 0) continue;
          const a = project(f, j, c, s), b = project(f, parents[j], c, s);
          ctx.moveTo(ox + scale * (a[0] - lo[0]), canvas.height - oy - scale * (a[1] - lo[1]));
          ctx.lineTo(ox + scale * (b[0] - lo[0]), canvas.height - oy - scale * (b[1] - lo[1]));
        }
        ctx.stroke();
        now.textContent = clip.label + " (" + (frame + 1) + "/" + clip.frames.length + ")";
        drawn++;
        frame++;
        if (frame >= clip.frames.length) { frame = 0; k = (k + 1) % clips.length; }
      }
      requestAnimationFrame(draw);
    }
    requestAnimationFrame(draw);
  });
  setTimeout(function () {
    document.body.dataset.framesDrawn = drawn;
    console.log("pdbv report: " + drawn + " skeleton frames drawn");
  }, 1000);
})();
"""


def vocabulary_page(data: dict, pictures: dict[str, str]) -> str:
    """The HTML page of :func:`vocabulary_page_data`'s ``data``; ``pictures`` maps a picture's
    key (``vocabulary``, ``evaluation``) to the file name the page refers to."""
    meta = data["metadata"]
    prims = data["primitives"]
    ids = [int(p["primitive"]) for p in prims]
    title = f"{data['dataset']}: {data['name']} (version {data['version']})"
    facts = ", ".join(f"{label} {html.escape(str(meta[k]))}" for k, label in
                      (("segmentation", "segmentation"), ("embedding_method", "embedding"), ("grouping", "grouping"))
                      if meta.get(k) is not None)
    exemplar_total = sum(int(p["exemplars"]) for p in prims)
    cards = []
    for p in prims:
        i = int(p["primitive"])
        clips = data["clips"][i]
        n_ex = sum(c["kind"] == "exemplar" for c in clips)
        cards.append(
            f'<div class="card" id="primitive-{i}"><h3>primitive {i}</h3>'
            f'<div>{int(p["exemplars"])} exemplar(s), {float(p["mean_frames"]):.0f} frames on average; '
            f'meta behaviour {html.escape(str(p.get("level2", "")))}</div>'
            f'<canvas width="230" height="230" data-primitive="{i}"></canvas>'
            f'<div class="now"></div><div>plays {n_ex} exemplar(s) and {len(clips) - n_ex} sample(s)</div></div>')
    evaluation = ""
    if data["evaluation"] is not None:
        columns = list(data["evaluation"][0]) if data["evaluation"] else []
        evaluation = (f"<h2>Evaluation</h2>{_table(data['evaluation'], columns)}"
                      + (f'<img src="{pictures["evaluation"]}" alt="evaluation">' if "evaluation" in pictures else ""))
    clips_json = json.dumps({"parents": data["parents"], "clips": {str(k): v for k, v in data["clips"].items()}},
                            separators=(",", ":")).replace("</", "<\\/")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{_STYLE}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p>{len(prims)} primitives from {exemplar_total} exemplars; {facts}.</p>
<h2>Primitives</h2>
<p class="legend"><span><i class="sw" style="background:#333"></i> exemplar (the source frames)</span>
<span><i class="sw" style="background:#d9730d"></i> sample (a trajectory of the primitive's flowfield)</span>
Each skeleton is seen from the front-left, scaled to fit its clips.</p>
<div class="cards">{"".join(cards)}</div>
<h2>The vocabulary</h2>
<img src="{pictures["vocabulary"]}" alt="the vocabulary's picture">
<h2>Transitions (level 1: probability of the next primitive)</h2>
{_transition_matrix(data["transitions"], ids)}
<h2>Meta levels</h2>
{_meta_levels(data["meta_levels"])}
{evaluation}
<script id="pdbv-clips" type="application/json">{clips_json}</script>
<script>{_SCRIPT}</script>
</body></html>
"""


def write_vocabulary_report(cat: Catalog, dataset: str, folder: str | Path, name: str = "vocabulary",
                            exemplars: int = 4, samples: int = 2) -> Path:
    """Write ``index.html`` and its pictures (``vocabulary.png``, ``evaluation.png``) into
    ``folder``; the page's path."""
    data = vocabulary_page_data(cat, dataset, name, exemplars, samples)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    for key, png in data["pictures"].items():
        files[key] = f"{key}.png"
        (folder / files[key]).write_bytes(png)
    page = folder / "index.html"
    page.write_text(vocabulary_page(data, files), encoding="utf-8")
    return page
