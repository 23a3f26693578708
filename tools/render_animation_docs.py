"""Write the FAP mapping table of docs/animation.md from the code (and its frame strip).

    python tools/render_animation_docs.py            # the table only (fast)
    python tools/render_animation_docs.py --figures  # also docs/animation_mie_*.png

The table lists, for every MPEG-4 FAP, what it moves and how on the default head: the blend
shapes each direction is carried by (chosen on the head's own transferred shapes) and whether
the MRBF corrective carries it alone.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from kabuki_jax.animate import FAP_TABLE, build_rig, mie_sequence
from kabuki_jax.face import load_head

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "animation.md"
BEGIN, END = "<!-- fap-table:begin -->", "<!-- fap-table:end -->"


def fap_table(rig) -> str:
    rows = [
        "| FAP | name | FDP | unit | + direction | blend shapes (+) | blend shapes (−) | region |",
        "|---:|---|---|---|---|---|---|---|",
    ]
    for f in FAP_TABLE.values():
        gain = rig.gains.get(f.number)
        if f.kind == "move" and gain is not None:
            pos, neg = (
                " + ".join(rig.target_names[k] for k in gain.shapes.get(d, ())) or "MRBF only"
                for d in (1, -1)
            )
            region = f.region or ""
        elif f.kind in ("eye", "head"):
            pos = neg = "rotation" + (
                " of the eyeball about its centre" if f.kind == "eye" else " about 7.1"
            )
            region = "eyeball" if f.kind == "eye" else "whole head"
        elif f.kind == "eye_thrust":
            pos = neg = "translation of the eyeball"
            region = "eyeball"
        else:
            pos = neg = "not modelled"
            region = ""
        direction = f.direction
        if f.kind == "move" and "(" not in direction:
            direction += f" ({'+' if f.sign > 0 else '−'}{f.axis})"
        rows.append(
            f"| {f.number} | `{f.name}` | {f.fdp or '—'} | {f.unit or '—'} | "
            f"{direction} | {pos} | {neg} | {region} |"
        )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--figures", action="store_true")
    args = ap.parse_args()
    head = load_head()
    rig = build_rig(head, head.vertices)
    text = DOC.read_text(encoding="utf-8")
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    DOC.write_text(text[:a] + "\n" + fap_table(rig) + "\n" + text[b:], encoding="utf-8")
    print(f"wrote the FAP table of {DOC}")
    if args.figures:
        from PIL import Image

        from kabuki_jax import demo
        from kabuki_jax.animate import animate, render_frames

        del demo
        anim = animate(rig, mie_sequence())
        frames = render_frames(anim, size=320, frames=[0, 14, 24, 29, 45, 74])
        Image.fromarray(np.concatenate(frames, axis=1)).save(
            ROOT / "docs" / "animation_mie_generic.png"
        )


if __name__ == "__main__":
    main()
