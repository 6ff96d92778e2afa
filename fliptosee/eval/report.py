"""Markdown tables and figures from ``results/*.json``, with the paper's numbers beside ours.

- ``table1.md``: the paper's Table I.  Density ranking for every method (plus
  FlipToSee = vMF-MDN, joint ranking, candidate-aligned head, and the floors),
  Block ID and Block OOD: Success@1, Checks@5, Recall@1, Recall@5.
- ``table2.md``: the paper's Table II.  Density / robustness / joint ranking x
  mode-supervised / candidate-aligned head for GMM-MDN and vMF-MDN: Success@1
  on ID, OOD and YCB.  The density ranking uses no robustness head, so its row
  is one number shown under both supervisions.
- ``table2.png``: Table II as bars.
- ``curves_<set>.png``: Success@k and Recall@k against k for every Table I row
  (``curves_ycb.png`` is the paper's figure), each in its own colour and marker, the
  paper's values as hollow markers, the legend beside the panels.
- ``<run name>.md``: every variant of the run's sets, all k.

Every result file in ``results_dir`` is used, so a blocks run and a YCB run
written to the same folder fill one Table II.  Success and Recall are in %,
Checks in checks; learned methods show mean +- sample std over their
checkpoints (seeds).  Subset runs (``max_objects``) are flagged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fliptosee.atomic import save_png, write_atomic

FLIPTOSEE = "vmf-joint-candidate_aligned"
HULL = "vmf_hull-joint-candidate_aligned"   # ours: FlipToSee with the observed hull check
MIRROR = "vmf_mirror-joint-candidate_aligned"   # ours: FlipToSee averaged with its mirror image
# Only the paper numbers this project was given (issue 6); every other cell stays blank.
PAPER: dict[tuple[str, str, str], float] = {
    ("vmf", "id", "success@1"): 96.93, ("vmf", "ood", "success@1"): 93.25,
    (FLIPTOSEE, "id", "success@1"): 98.35, (FLIPTOSEE, "ood", "success@1"): 95.28,
    (FLIPTOSEE, "ycb", "success@1"): 90.02,
    (FLIPTOSEE, "id", "recall@5"): 52.18, (FLIPTOSEE, "ood", "recall@5"): 43.73,
    (FLIPTOSEE, "id", "checks@5"): 1.05,
}
LABELS = {"chsa": "CHSA", "bbf": "BBF", "rpf": "RPF", "mlp": "MLP", "lsg": "LSG", "gmm": "GMM-MDN",
          "vmf": "vMF-MDN", FLIPTOSEE: "FlipToSee (vMF, joint, cand.-aligned)",
          HULL: "FlipToSee + hull check (ours)", "vmf_mirror": "vMF-MDN + mirror average (ours)",
          MIRROR: "FlipToSee + mirror average (ours)", "flip": "flip (+z)", "random": "random"}
# Curve figures: every Table I row has its own colour and its own marker (a test checks the rows
# of every eval config); colours from Trubetskoy's 20 distinct colours, FlipToSee in black.
CURVE_STYLES: dict[str, tuple[str, str]] = {
    "chsa": ("#4363d8", "o"), "bbf": ("#f58231", "s"), "rpf": ("#3cb44b", "^"), "mlp": ("#e6194b", "v"),
    "lsg": ("#911eb4", "D"), "gmm": ("#9a6324", "P"), "vmf": ("#f032e6", "X"), FLIPTOSEE: ("#000000", "*"),
    HULL: ("#808000", "h"), "vmf_mirror": ("#42d4f4", "<"), MIRROR: ("#469990", ">"),
    "flip": ("#a9a9a9", "p"), "random": ("#800000", "d"),
}
# Any other density-ranked method: line markers that no known row uses, in three more colours.
EXTRA_STYLES: list[tuple[str, str]] = [(c, m) for m in ("1", "2", "3", "4", "+", "x")
                                       for c in ("#000075", "#bfef45", "#ffe119")]
GEOMETRIC_ROWS = ("chsa", "bbf", "rpf")
LEARNED_ROWS = ("mlp", "lsg", "gmm", "vmf", FLIPTOSEE, HULL, "vmf_mirror", MIRROR)
FLOOR_ROWS = ("flip", "random")


# What must agree between the result documents of one set for their rows to share a table.
PROTOCOL = ("table", "split", "table_digest", "seed", "n_points", "max_targets")


def load_results(results_dir: str | Path) -> dict[tuple[str, str], dict]:
    """Every result document in a folder, by (set, variant).

    A folder gathers several runs (a config cut to some methods re-runs only those),
    so the documents of one set must agree on :data:`PROTOCOL`: the same views of the
    same table, and the same Recall@k denominator (documents written before
    ``max_targets`` was recorded used 14).

    Raises:
        ValueError: two documents of one set that disagree, naming both files.
    """
    out, first = {}, {}
    for path in sorted(Path(results_dir).glob("*__*.json")):
        doc = json.loads(path.read_text())
        if not doc.get("schema", "").startswith("fliptosee.eval_result/"):
            continue
        doc.setdefault("max_targets", 14)
        protocol = {k: doc.get(k) for k in PROTOCOL}
        seen_path, seen = first.setdefault(doc["set"], (path, protocol))
        if protocol != seen:
            diff = ", ".join(f"{k} {seen[k]!r} vs {protocol[k]!r}" for k in PROTOCOL if seen[k] != protocol[k])
            raise ValueError(f"{results_dir}: {seen_path.name} and {path.name} are set {doc['set']!r} results "
                             f"of different runs ({diff}); re-run the older one's methods into this folder "
                             f"or give the run another results_dir")
        out[(doc["set"], doc["variant"])] = doc
    return out


def metric(doc: dict | None, name: str) -> tuple[float, float] | None:
    """(mean, std) of ``"success@1"``-style metric names (success/checks/recall @ k), or None.

    Success and Recall are returned in %, Checks as a count.
    """
    if doc is None:
        return None
    kind, k = name.split("@")
    if int(k) not in doc["k"]:
        return None
    i = doc["k"].index(int(k))
    scale = 1.0 if kind == "checks" else 100.0
    return doc[kind]["mean"][i] * scale, doc[kind]["std"][i] * scale


def cell(results: dict, set_name: str, variant: str, name: str, paper: bool = True) -> str:
    """``97.10 ± 0.40 (paper 96.93)`` (the paper's value only with ``paper``); ``–`` without a result."""
    doc = results.get((set_name, variant))
    m = metric(doc, name)
    digits = 2
    text = "–" if m is None or not np.isfinite(m[0]) else (
        f"{m[0]:.{digits}f} ± {m[1]:.{digits}f}" if doc["n_checkpoints"] > 1 else f"{m[0]:.{digits}f}")
    ref = PAPER.get((variant, set_name, name)) if paper else None
    return text if ref is None else f"{text} (paper {ref:.2f})"


def _table_one_rows(results: dict) -> list[str]:
    """Variant ids of Table I: known rows in the paper's order, then any other density-ranked method."""
    known = GEOMETRIC_ROWS + LEARNED_ROWS + FLOOR_ROWS
    extra = sorted({v for (_, v), d in results.items() if v not in known and d["ranking"] == "density"})
    return list(GEOMETRIC_ROWS + LEARNED_ROWS) + extra + list(FLOOR_ROWS)


def _label(results: dict, variant: str) -> str:
    if variant in LABELS:
        return LABELS[variant]
    docs = [d for (_, v), d in results.items() if v == variant]
    return docs[0]["label"] if docs else variant


def _notes(results: dict, keys) -> list[str]:
    subsets: dict[str, set] = {}
    for key in keys:
        d = results.get(key)
        if d is not None and d["n_objects"] < d["n_objects_in_split"]:
            subsets.setdefault(key[0], set()).add(f"{d['n_objects']} of {d['n_objects_in_split']}")
    notes = [f"{s}: {' / '.join(sorted(n))} objects" for s, n in sorted(subsets.items())]
    seeds: dict[str, dict[int, set]] = {}   # label -> checkpoint count -> sets
    for key in keys:
        d = results.get(key)
        if d is not None and d["learned"]:
            seeds.setdefault(d["label"], {}).setdefault(d["n_checkpoints"], set()).add(key[0])

    def counts(by_n: dict[int, set]) -> str:   # "3", or "3 (id, ood), 1 (ycb)" where the sets differ
        if len(by_n) == 1:
            return str(next(iter(by_n)))
        return ", ".join(f"{n} ({', '.join(sorted(sets))})" for n, sets in sorted(by_n.items(), reverse=True))

    lines = ["- Learned methods: mean ± sample std over checkpoints (seeds): "
             + ", ".join(f"{label} {counts(by_n)}" for label, by_n in sorted(seeds.items())) + "."] if seeds else []
    if notes:
        lines.append("- **Subset runs, not comparable with the paper:** " + "; ".join(notes) + ".")
    return lines


def table_one(results: dict) -> str:
    """Markdown of Table I (density ranking; ID and OOD)."""
    metrics = ("success@1", "checks@5", "recall@1", "recall@5")
    head = ["Method"] + [f"{s.upper()} {m[0].upper()}{m[1:]}" for s in ("id", "ood") for m in metrics]
    lines = ["# Table I: density ranking, Block ID (test) and Block OOD", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = _table_one_rows(results)
    for v in rows:
        lines.append("| " + " | ".join([_label(results, v)] + [cell(results, s, v, m) for s in ("id", "ood")
                                                                for m in metrics]) + " |")
    lines += ["", "Success and Recall in %, Checks in verifications (capped at k = 5). ε = 10°.",
              ("- (paper x): the paper's value, only where issue 6 gives it. The issue gives Recall@5 "
               "(ID 52.18, OOD 43.73) and Checks@5 (ID 1.05) without naming the row; they are shown on "
               "the FlipToSee row (Recall@5 of the vMF-MDN row is the same number for one checkpoint: "
               "the joint ranking reorders the same top-5 candidates)."),
              ("- flip has one proposal, so its Success@k = Success@1 and its Recall@k stays at the share of "
               "modes that +z matches.")]
    lines += _notes(results, [(s, v) for s in ("id", "ood") for v in rows])
    return "\n".join(lines) + "\n"


def table_two(results: dict) -> str:
    """Markdown of Table II (ranking x supervision for GMM-MDN and vMF-MDN; Success@1)."""
    sets = ("id", "ood", "ycb")
    heads = (("mode_supervised", "mode-sup."), ("candidate_aligned", "cand.-aligned"))
    head = ["Method", "Ranking"] + [f"{h} {s.upper()}" for _, h in heads for s in sets]
    lines = ["# Table II: ranking × robustness supervision, Success@1 (%)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = []
    for method in ("gmm", "vmf"):
        for ranking in ("density", "robustness", "joint"):
            row = [LABELS[method], ranking]
            for h, _ in heads:
                v = method if ranking == "density" else f"{method}-{ranking}-{h}"
                row += [cell(results, s, v, "success@1") for s in sets]
                keys += [(s, v) for s in sets]
            lines.append("| " + " | ".join(row) + " |")
    lines += ["", ("- The density ranking uses no robustness head: its row is one evaluation, shown under "
                   "both supervisions."), "- (paper x): the paper's value, only where issue 6 gives it."]
    lines += _notes(results, keys)
    return "\n".join(lines) + "\n"


def summary_table(results: dict, set_names) -> str:
    """Markdown of every variant of the given sets at every k."""
    lines = []
    for s in set_names:
        docs = sorted((d for (sn, _), d in results.items() if sn == s), key=lambda d: d["variant"])
        if not docs:
            continue
        ks = docs[0]["k"]
        head = ["Variant"] + [f"S@{k}" for k in ks] + [f"C@{ks[-1]}"] + [f"R@{k}" for k in ks] + \
            ["objects", "views", "checks run"]
        d0 = docs[0]
        lines += [f"## {s}: {d0['table']} split {d0['split']}", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for d in docs:
            row = [d["variant"]] + [cell(results, s, d["variant"], f"success@{k}", False) for k in ks] + \
                [cell(results, s, d["variant"], f"checks@{ks[-1]}", False)] + \
                [cell(results, s, d["variant"], f"recall@{k}", False) for k in ks] + \
                [f"{d['n_objects']}/{d['n_objects_in_split']}", str(d["n_views"]),
                 str(sum(p["verifications"] for p in d["per_checkpoint"]))]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def curve_styles(rows) -> dict[str, tuple[str, str]]:
    """(colour, marker) of each Table I row in a curve figure: :data:`CURVE_STYLES` for the
    known rows, then :data:`EXTRA_STYLES` in turn for any other (cycling past its 18)."""
    extras = iter(EXTRA_STYLES * (1 + len(rows) // len(EXTRA_STYLES)))
    return {v: CURVE_STYLES[v] if v in CURVE_STYLES else next(extras) for v in rows}


def curves_figure(results: dict, set_name: str):
    """The figure of :func:`plot_curves` (a matplotlib ``Figure``), or None without results.

    Panels: Success@k, Recall@k, and the legend in a third column of its own, so it hides no
    curve.  Each row has its own colour and marker (:func:`curve_styles`); the paper's values
    (:data:`PAPER`, Success@k and Recall@k only) are the row's marker, hollow and larger.
    """
    rows = [v for v in _table_one_rows(results) if (set_name, v) in results]
    if not rows:
        return None
    from matplotlib.figure import Figure   # no pyplot: never touches the caller's backend

    fig = Figure(figsize=(11.5, 4.6))
    *axes, legend_ax = fig.subplots(1, 3, gridspec_kw={"width_ratios": (1, 1, 0.6)})
    panels = (("success", "Success@k (%)"), ("recall", "Recall@k (%)"))
    legend = {}   # label -> handle, in plot order: each row, then its paper values (on either panel)
    for v, (colour, marker) in curve_styles(rows).items():
        d, label = results[(set_name, v)], _label(results, v)
        k = np.array(d["k"])
        for ax, (name, _) in zip(axes, panels):
            legend.setdefault(label, ax.errorbar(
                k, 100 * np.array(d[name]["mean"]), yerr=100 * np.array(d[name]["std"]),
                linestyle="--" if v in FLOOR_ROWS else "-", color=colour, marker=marker, markersize=5, capsize=2))
            paper = [(kk, PAPER[(v, set_name, f"{name}@{kk}")]) for kk in d["k"]
                     if (v, set_name, f"{name}@{kk}") in PAPER]
            if paper:
                legend.setdefault(f"{label}: paper", ax.plot(
                    *np.array(paper).T, linestyle="none", marker=marker, markersize=11, markerfacecolor="none",
                    color=colour, markeredgewidth=1.6, zorder=5)[0])
    for ax, (_, ylabel) in zip(axes, panels):
        ax.set_xlabel("k")
        ax.set_ylabel(ylabel)
        ax.set_xticks(k)
        ax.grid(alpha=0.3)
    legend_ax.axis("off")
    legend_ax.legend(legend.values(), legend.keys(), loc="center left", fontsize=8, frameon=False)
    d = results[(set_name, rows[0])]
    subset = "" if d["n_objects"] == d["n_objects_in_split"] else \
        f" (subset: {d['n_objects']}/{d['n_objects_in_split']} objects)"
    fig.suptitle(f"{set_name}: {d['table']} split {d['split']}{subset}")
    fig.tight_layout()
    return fig


def plot_curves(results: dict, set_name: str, path: str | Path) -> Path | None:
    """Success@k and Recall@k against k for every Table I row of one set (PNG; see
    :func:`curves_figure`); None if no results."""
    fig = curves_figure(results, set_name)
    return None if fig is None else save_png(fig, path)   # atomic: two runs may share a results folder


def plot_table_two(results: dict, path: str | Path) -> Path | None:
    """Table II as bars: Success@1 per ranking x supervision, GMM-MDN and vMF-MDN, one panel per set."""
    sets = [s for s in ("id", "ood", "ycb") if any((s, m) in results for m in ("gmm", "vmf"))]
    if not sets:
        return None
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    bars = [("density", None)] + [(r, h) for r in ("robustness", "joint") for h in ("mode_supervised",
                                                                                   "candidate_aligned")]
    fig = Figure(figsize=(4.2 * len(sets), 3.8))
    axes = fig.subplots(1, len(sets), sharey=True, squeeze=False)
    width = 0.8 / len(bars)
    for ax, s in zip(axes[0], sets):
        for j, (ranking, head) in enumerate(bars):
            values = []
            for method in ("gmm", "vmf"):
                m = metric(results.get((s, method if head is None else f"{method}-{ranking}-{head}")),
                           "success@1")
                values.append((np.nan, 0.0) if m is None else m)
            mean, std = np.array(values).T
            label = ranking if head is None else f"{ranking}, {head.replace('_', '-')}"
            ax.bar(np.arange(2) + (j - (len(bars) - 1) / 2) * width, mean, width, yerr=std, capsize=2,
                   color=colormaps["tab10"](j), label=label)
        ax.set_xticks(range(2), [LABELS["gmm"], LABELS["vmf"]])
        ax.set_title(s.upper())
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("Success@1 (%)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    return _save_figure(fig, path)


def _save_figure(fig, path: str | Path) -> Path:
    fig.tight_layout()
    return save_png(fig, path)   # atomic: two runs may share a results folder


def write_reports(results_dir: str | Path, run_name: str, set_names) -> list[Path]:
    """Write table1.md, table2.md, ``<run_name>.md``, ``curves_<set>.png`` and table2.png; return their paths."""
    results_dir = Path(results_dir)
    results = load_results(results_dir)
    out = []
    for name, text in (("table1.md", table_one(results)), ("table2.md", table_two(results)),
                       (f"{run_name}.md", f"# Evaluation `{run_name}`\n\n" + summary_table(results, set_names))):
        write_atomic(results_dir / name, text)
        out.append(results_dir / name)
    figures = [plot_curves(results, s, results_dir / f"curves_{s}.png") for s in set_names]
    figures.append(plot_table_two(results, results_dir / "table2.png"))
    return out + [p for p in figures if p is not None]
