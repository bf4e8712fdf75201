"""Individuation: is each reading's static/dynamic label right?

The paper's first object stage splits the readings of a scan into *static*
(the endpoint lies in a permanent cell) and *dynamic* (it lies in a
transient one); the dynamic ones become snapshots of objects. The simulator
knows what every beam hit, so each label can be checked:

* truth **dynamic**: the beam hit an entity (``beam_entity ≥ 1``) — an
  object or a person, moving or not, because an object standing where the
  robot once saw free space is exactly what the label should pick out;
* truth **static**: the beam hit the static world (``beam_entity == 0``);
* **excluded**: the beam had no return in truth (``−1``), or the run had no
  valid reading for it (label ``−1`` in ``labels.npz``): neither side then
  says anything about an obstacle there.

Readings the run left **unlabelled** (label 2: the endpoint fell in a cell
the grid had no opinion about yet) are counted separately and reported as a
rate; for precision and recall they count as *not dynamic* — an unlabelled
reading never becomes part of a snapshot, so it is a miss if truth says
dynamic and harmless if truth says static.

Dynamic precision = TP / (TP + FP), recall = TP / (TP + FN) with TP a
reading labelled dynamic that hit an entity; the static scores are the same
with the roles swapped (an unlabelled reading is then "not static").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.eval.runfiles import RunFileError
from objectmap.eval.trajectory import associate
from objectmap.runfolder.reader import run_file
from objectmap.sim.truth import Truth
from objectmap.types import ReadingLabel

NO_READING = -1


def _ratio(a: int, b: int) -> float:
    return a / b if b else math.nan


@dataclass(frozen=True)
class LabelScores:
    """Counts and scores of the dynamic label over the evaluated readings."""

    readings: int  # evaluated (neither side excluded)
    excluded: int
    true_dynamic: int
    true_static: int
    true_positives: int  # labelled dynamic, hit an entity
    false_positives: int  # labelled dynamic, hit the static world
    false_negatives: int  # not labelled dynamic, hit an entity
    labelled_static: int
    static_correct: int  # labelled static, hit the static world
    unlabelled: int
    unlabelled_dynamic: int  # unlabelled among the truth-dynamic readings
    scans: int = 0

    @property
    def precision(self) -> float:
        return _ratio(self.true_positives, self.true_positives + self.false_positives)

    @property
    def recall(self) -> float:
        return _ratio(self.true_positives, self.true_dynamic)

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else math.nan

    @property
    def static_precision(self) -> float:
        return _ratio(self.static_correct, self.labelled_static)

    @property
    def static_recall(self) -> float:
        return _ratio(self.static_correct, self.true_static)

    @property
    def unlabelled_rate(self) -> float:
        return _ratio(self.unlabelled, self.readings)

    def metrics(self, prefix: str = "individuation") -> dict[str, float]:
        return {
            f"{prefix}.dynamic_precision": self.precision,
            f"{prefix}.dynamic_recall": self.recall,
            f"{prefix}.dynamic_f1": self.f1,
            f"{prefix}.static_precision": self.static_precision,
            f"{prefix}.static_recall": self.static_recall,
            f"{prefix}.unlabelled_rate": self.unlabelled_rate,
            f"{prefix}.readings": float(self.readings),
            f"{prefix}.true_dynamic": float(self.true_dynamic),
        }

    def to_dict(self) -> dict:
        out = dict(self.__dict__)
        for k in ("precision", "recall", "f1", "static_precision", "static_recall", "unlabelled_rate"):
            v = getattr(self, k)
            out[k] = None if math.isnan(v) else v
        return out

    def to_markdown(self) -> str:
        def pct(v: float) -> str:
            return "–" if math.isnan(v) else f"{100 * v:.1f} %"

        unlabelled = f"{pct(self.unlabelled_rate)} ({self.unlabelled}, {self.unlabelled_dynamic} of them truth-dynamic)"
        rows = [
            ("dynamic precision", pct(self.precision)), ("dynamic recall", pct(self.recall)),
            ("dynamic F1", pct(self.f1)), ("static precision", pct(self.static_precision)),
            ("static recall", pct(self.static_recall)),
            ("unlabelled (counted as not dynamic)", unlabelled),
            ("readings evaluated", f"{self.readings} ({self.true_dynamic} truth-dynamic) in {self.scans} scans"),
            ("readings excluded (no return / no valid reading)", self.excluded),
        ]
        return "| individuation (per reading) | value |\n| --- | --- |\n" + "".join(f"| {k} | {v} |\n" for k, v in rows)


def label_scores(predicted: np.ndarray, truth_entity: np.ndarray, *, scans: int = 0) -> LabelScores:
    """Score run labels (−1 no valid reading, 0 static, 1 dynamic, 2
    unlabelled) against beam truth (−1 no return, 0 static world, k ≥ 1 an
    entity), element by element; both arrays have one shape."""
    pred = np.asarray(predicted)
    truth = np.asarray(truth_entity)
    if pred.shape != truth.shape:
        raise ValueError(f"labels have shape {pred.shape} but the beam truth {truth.shape}")
    allowed = (NO_READING, int(ReadingLabel.STATIC), int(ReadingLabel.DYNAMIC), int(ReadingLabel.UNLABELLED))
    if pred.size and not np.isin(pred, allowed).all():
        raise ValueError(f"labels must be one of {allowed}, found {sorted(set(np.unique(pred).tolist()) - set(allowed))}")
    if truth.size and truth.min() < -1:
        raise ValueError(f"beam truth must be ≥ −1, found {int(truth.min())}")
    use = (pred != NO_READING) & (truth != -1)
    p, t = pred[use], truth[use]
    dyn_true = t >= 1
    dyn_pred = p == int(ReadingLabel.DYNAMIC)
    stat_pred = p == int(ReadingLabel.STATIC)
    unl = p == int(ReadingLabel.UNLABELLED)
    return LabelScores(
        readings=int(use.sum()),
        excluded=int(use.size - use.sum()),
        true_dynamic=int(dyn_true.sum()),
        true_static=int((~dyn_true).sum()),
        true_positives=int((dyn_pred & dyn_true).sum()),
        false_positives=int((dyn_pred & ~dyn_true).sum()),
        false_negatives=int((~dyn_pred & dyn_true).sum()),
        labelled_static=int(stat_pred.sum()),
        static_correct=int((stat_pred & ~dyn_true).sum()),
        unlabelled=int(unl.sum()),
        unlabelled_dynamic=int((unl & dyn_true).sum()),
        scans=scans,
    )


def run_labels_against(run_dir: str | Path, truth: Truth, *, tolerance_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray, int]:
    """The run's ``labels.npz`` and the beam truth of the same scans, as two
    equal (scans, beams) arrays, plus the number of truth scans the run lacks.

    Scans are paired by stamp; a paired scan must have the truth's beam count
    (the run read the simulator's own log)."""
    from objectmap.runfolder import read_labels

    path = run_file(run_dir, "labels.npz")
    try:
        stamps, rows = read_labels(path)
    except (OSError, ValueError, KeyError) as exc:
        raise RunFileError(f"{path}: not a readable labels file: {exc}") from None
    beams = truth.beam_entity.shape[1]
    it, ir = associate(truth.stamps, stamps, tolerance_s)
    if len(it) == 0:
        raise RunFileError(f"{path}: no scan stamp lies within {tolerance_s} s of a truth stamp "
                           "(is this a run of the simulation's log.clf?)")
    lengths = np.array([len(rows[i]) for i in ir])
    bad = np.flatnonzero(lengths != beams)
    if len(bad):
        k = int(ir[bad[0]])
        raise RunFileError(f"{path}: scan {k} (stamp {stamps[k]:.6f}) has {lengths[bad[0]]} beams, "
                           f"the truth has {beams}")
    labels = np.stack([rows[i] for i in ir]) if len(ir) else np.zeros((0, beams), np.int8)
    return labels, truth.beam_entity[it], truth.scans - len(it)


def evaluate_labels(run_dir: str | Path, truth: Truth, *, tolerance_s: float = 1e-3) -> LabelScores:
    """:func:`label_scores` of a run folder against a simulation's truth."""
    labels, beam_truth, _ = run_labels_against(run_dir, truth, tolerance_s=tolerance_s)
    return label_scores(labels, beam_truth, scans=len(labels))
