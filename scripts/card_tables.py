#!/usr/bin/env python3
"""The model card's accuracy tables from scripts/card.sh's per-row eval reports.

    python3 scripts/card_tables.py OUT                 # Markdown tables on stdout
    python3 scripts/card_tables.py --compare A B       # row by row, B against A

OUT/rows/<row>.json are `maskedfusion eval --json` reports. --compare prints, for every row both
runs measured, ADD(-S) < 0.1d, the missed objects and the false detections of each, and how many
annotated objects pass in one run and fail in the other (an f16 copy against its f32 file should
flip few).
"""
import json
import sys
from pathlib import Path

SPLITS = {"test": "synthetic test", "clut": "cluttered test", "lmo": "LM-O real"}

# (row, label) per table, in the card's order.
PAPER = [
    ("test-gt", "annotated"),
    ("test-gt-icp", "annotated, ICP 30"),
    ("test-seg", "SegNet"),
    ("test-seg-icp", "SegNet, ICP 30"),
    ("clut-gt", "annotated"),
    ("clut-seg", "SegNet"),
    ("lmo-gt", "annotated"),
    ("lmo-gt-icp", "annotated, ICP 30"),
    ("lmo-seg", "SegNet"),
    ("lmo-seg-icp", "SegNet, ICP 30"),
]
OPTIONS = [
    ("test-gt-vote", "annotated, vote"),
    ("test-gt-vote-icp-hyp", "annotated, vote, ICP 30, 8 hypotheses"),
    ("test-gt-vote-icp-hyp-flips", "annotated, vote, ICP 30, 8 hypotheses, half-turns"),
    ("test-gt-vote-icp-hyp-turns", "annotated, vote, ICP 30, 8 hypotheses, quarter turns"),
    ("test-gt-vote-icp100-hyp-turns", "annotated, vote, ICP 100, 8 hypotheses, quarter turns"),
    ("test-seg-vote", "SegNet, vote"),
    ("test-seg-vote-grow", "SegNet, vote, growth"),
    ("test-seg-all", "SegNet, everything"),
    ("test-seg-all-icp100", "SegNet, everything with ICP 100"),
    ("test-seg-demo", "SegNet, the demo page's options"),
    ("test-seg-demo-filter", "SegNet, the demo page's options and filter"),
    ("clut-gt-vote-icp-hyp", "annotated, vote, ICP 30, 8 hypotheses"),
    ("clut-gt-vote-icp-hyp-flips", "annotated, vote, ICP 30, 8 hypotheses, half-turns"),
    ("clut-gt-vote-icp-hyp-turns", "annotated, vote, ICP 30, 8 hypotheses, quarter turns"),
    ("clut-gt-vote-icp100-hyp-turns", "annotated, vote, ICP 100, 8 hypotheses, quarter turns"),
    ("clut-seg-vote-grow", "SegNet, vote, growth"),
    ("clut-seg-all", "SegNet, everything"),
    ("clut-seg-all-icp100", "SegNet, everything with ICP 100"),
    ("lmo-gt-vote-icp-hyp", "annotated, vote, ICP 30, 8 hypotheses"),
    ("lmo-gt-vote-icp-hyp-flips", "annotated, vote, ICP 30, 8 hypotheses, half-turns"),
    ("lmo-gt-vote-icp-hyp-turns", "annotated, vote, ICP 30, 8 hypotheses, quarter turns"),
    ("lmo-gt-vote-icp100-hyp-turns", "annotated, vote, ICP 100, 8 hypotheses, quarter turns"),
    ("lmo-seg-vote-grow", "SegNet, vote, growth"),
    ("lmo-seg-all", "SegNet, everything"),
    ("lmo-seg-all-icp100", "SegNet, everything with ICP 100"),
]
IOU = [
    ("test-seg", "SegNet (the paper's clean-up)"),
    ("test-seg-vote-grow", "growth"),
    ("test-seg-all", "everything"),
    ("clut-seg", "SegNet"),
    ("clut-seg-vote-grow", "growth"),
    ("clut-seg-all", "everything"),
    ("lmo-seg", "SegNet"),
    ("lmo-seg-vote-grow", "growth"),
    ("lmo-seg-all", "everything"),
]
YCB = ["test-gt", "test-gt-icp", "test-seg", "test-seg-icp", "test-gt-vote", "test-gt-vote-icp-hyp", "test-gt-vote-icp-hyp-flips", "test-gt-vote-icp-hyp-turns", "test-gt-vote-icp100-hyp-turns",
       "test-seg-vote-grow", "test-seg-all", "test-seg-all-icp100", "clut-gt", "clut-seg", "lmo-gt", "lmo-gt-icp", "lmo-seg",
       "lmo-seg-all"]
LABELS = dict(PAPER + OPTIONS)


def load(out):
    rows = {}
    for p in sorted((Path(out) / "rows").glob("*.json")):
        rows[p.stem] = json.loads(p.read_text())
    if not rows:
        sys.exit(f"card_tables: no reports in {out}/rows")
    return rows


def title(tag, label=None, count=None):
    split = SPLITS[tag.split('-')[0]] + ("" if count is None else f" ({count})")
    return f"{split}, {label or LABELS[tag]}"


def pct(v):
    return "–" if v is None else f"{100 * v:.1f} %"


def mm(v):
    return "–" if v is None else f"{1000 * v:.1f} mm"


def classes(rows):
    seen = {}
    for r in rows.values():
        for o in r["objects"]:
            seen[o["obj_id"]] = o["name"]
    return [seen[k] for k in sorted(seen)]


def per_object(report, names, key):
    by = {o["name"]: o for o in report["objects"]}
    return [pct(by[n][key]) if n in by else "–" for n in names]


def tables(rows):
    names = classes(rows)
    head = "| split, masks, options | " + " | ".join(names)
    out = []
    for caption, spec in (("MaskedFusion as in the paper", PAPER), ("With the SDK's options beyond the paper", OPTIONS)):
        out += [f"**{caption}** (ADD(-S) < 0.1d):", "", head + " | all | missed |", "|---|" + "---:|" * (len(names) + 2)]
        counted = set()
        for tag, label in spec:
            if tag in rows:
                r = rows[tag]
                split = tag.split("-")[0]
                # The first row of each split in the first table says how many objects it has.
                count = r["overall"]["count"] if spec is PAPER and split not in counted else None
                counted.add(split)
                cells = per_object(r, names, "add_01d") + [f"**{pct(r['overall']['add_01d'])}**", str(r["overall"]["missed"])]
                out.append(f"| {title(tag, label, count)} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["**Segmentation IoU**:", "", head + " | mean |", "|---|" + "---:|" * (len(names) + 1)]
    for tag, label in IOU:
        if tag in rows:
            r = rows[tag]
            out.append(f"| {title(tag, label)} | " + " | ".join(per_object(r, names, "seg_iou")) + f" | {pct(r['overall']['seg_iou'])} |")
    out += ["", "**YCB-Video measures and errors**:", "",
            "| split, masks, options | ADD(-S) < 0.1d | ADD-S AUC (10 cm) | ADD-S < 2 cm | mean error | median t error | median R error | seg. IoU |",
            "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for tag in YCB:
        if tag in rows:
            o = rows[tag]["overall"]
            rot = "–" if o.get("median_rot_err_deg") is None else f"{o['median_rot_err_deg']:.1f}°"
            out.append(f"| {title(tag)} | **{pct(o['add_01d'])}** | {pct(o['auc_adds'])} | {pct(o['lt_2cm'])} | "
                       f"{mm(o.get('mean_err_m'))} | {mm(o.get('median_trans_err_m'))} | {rot} | {pct(o.get('seg_iou'))} |")
    out += ["", "**False detections** (poses of a class the frame does not contain):", ""]
    for tag, _ in PAPER + OPTIONS:
        if tag in rows and rows[tag]["masks"] != "gt":
            out.append(f"- {title(tag)}: {rows[tag]['false_positives']} in {rows[tag]['frames']} frames")
    return "\n".join(out) + "\n"


def passes(report):
    # Instances in their report's order, which is the dataset's: the same in both runs.
    return [(i["frame"], i["obj_id"], i["pass_01d"]) for i in report["instances"]]


def compare(a, b):
    out = ["| row | ADD(-S) A | ADD(-S) B | missed A / B | false det. A / B | pass→fail | fail→pass |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for tag, _ in PAPER + OPTIONS:
        if tag not in a or tag not in b:
            continue
        pa, pb = passes(a[tag]), passes(b[tag])
        if [p[:2] for p in pa] != [p[:2] for p in pb]:
            sys.exit(f"card_tables: {tag}: the two runs did not measure the same objects")
        lost = sum(x[2] and not y[2] for x, y in zip(pa, pb))
        won = sum(y[2] and not x[2] for x, y in zip(pa, pb))
        oa, ob = a[tag]["overall"], b[tag]["overall"]
        fa, fb = a[tag]["false_positives"], b[tag]["false_positives"]
        out.append(f"| {title(tag)} | {pct(oa['add_01d'])} | {pct(ob['add_01d'])} | {oa['missed']} / {ob['missed']} | "
                   f"{fa} / {fb} | {lost} | {won} |")
    return "\n".join(out) + "\n"


def main(argv):
    if len(argv) == 2 and not argv[1].startswith("-"):
        sys.stdout.write(tables(load(argv[1])))
    elif len(argv) == 4 and argv[1] == "--compare":
        sys.stdout.write(compare(load(argv[2]), load(argv[3])))
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv)
