"""Small line charts as PNG, drawn with OpenCV (already a dependency): a PR curve with the
operating points marked, and rates against a threshold."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

W, H, M = 620, 460, 60  # panel size and margin
FONT = cv2.FONT_HERSHEY_SIMPLEX
COLOURS = [(200, 80, 20), (30, 140, 230), (60, 160, 60), (160, 40, 160), (40, 40, 200)]  # BGR


class Panel:
    def __init__(self, title: str, xlabel: str, ylabel: str, xmax: float = 1.0, ymax: float = 1.0):
        self.img = np.full((H, W, 3), 255, np.uint8)
        self.xmax, self.ymax = xmax, ymax
        self.legend: list[tuple[str, tuple[int, int, int]]] = []
        x0, y0, x1, y1 = M, M // 2 + 10, W - 20, H - M
        self.box = (x0, y0, x1, y1)
        cv2.rectangle(self.img, (x0, y0), (x1, y1), (0, 0, 0), 1)
        for k in range(6):
            f = k / 5
            gx = int(x0 + f * (x1 - x0))
            gy = int(y1 - f * (y1 - y0))
            cv2.line(self.img, (gx, y0), (gx, y1), (225, 225, 225), 1)
            cv2.line(self.img, (x0, gy), (x1, gy), (225, 225, 225), 1)
            cv2.putText(self.img, f"{f * xmax:.1f}", (gx - 12, y1 + 18), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
            ytick = f"{f * ymax:.1f}" if ymax == 1.0 else f"{f * ymax:.2f}"
            cv2.putText(self.img, ytick, (x0 - 36, gy + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(self.img, title, (x0, 22), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(self.img, xlabel, ((x0 + x1) // 2 - 40, H - 18), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(self.img, ylabel, (4, y0 - 6), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)

    def px(self, x: float, y: float) -> tuple[int, int]:
        x0, y0, x1, y1 = self.box
        return int(x0 + min(max(x / self.xmax, 0), 1) * (x1 - x0)), int(
            y1 - min(max(y / self.ymax, 0), 1) * (y1 - y0)
        )

    def line(self, xs, ys, label: str, colour) -> None:
        pts = [self.px(x, y) for x, y in zip(xs, ys, strict=True) if x is not None and y is not None]
        if len(pts) >= 2:
            cv2.polylines(self.img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
        for p in pts if len(pts) < 2 else ():
            cv2.circle(self.img, p, 3, colour, -1)
        self.legend.append((label, colour))

    def mark(self, x: float, y: float, label: str, colour, slot: int = 0) -> None:
        p = self.px(x, y)
        cv2.circle(self.img, p, 6, colour, 2, cv2.LINE_AA)
        width = cv2.getTextSize(label, FONT, 0.42, 1)[0][0]
        tx = p[0] + 8 if p[0] + 8 + width < self.box[2] else p[0] - 8 - width
        cv2.putText(self.img, label, (tx, p[1] - 6 + 14 * slot), FONT, 0.42, colour, 1, cv2.LINE_AA)

    def vline(self, x: float, label: str, colour, slot: int = 0) -> None:
        _, y0, _, y1 = self.box
        gx = self.px(x, 0)[0]
        cv2.line(self.img, (gx, y0), (gx, y1), colour, 1, cv2.LINE_AA)
        cv2.putText(self.img, label, (gx + 3, y0 + 14 + 14 * slot), FONT, 0.4, colour, 1, cv2.LINE_AA)

    def finish(self) -> np.ndarray:
        x1, y1 = self.box[2], self.box[3]
        for k, (label, colour) in enumerate(self.legend):
            y = y1 - 12 - 18 * (len(self.legend) - 1 - k)
            cv2.line(self.img, (x1 - 170, y - 4), (x1 - 150, y - 4), colour, 2)
            cv2.putText(self.img, label, (x1 - 145, y), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        return self.img


def save(path: Path, *panels: Panel) -> None:
    img = np.concatenate([p.finish() for p in panels], axis=1)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def pr_figure(path: Path, rows: list[dict], marks: dict[str, float], title: str) -> None:
    """Left: precision against recall over the threshold sweep, the marked thresholds circled.
    Right: precision, recall and false-positive rate against the threshold."""
    pr = Panel(f"{title}: precision vs recall", "recall", "precision")
    pr.line([r["recall"] for r in rows], [r["precision"] for r in rows], "threshold sweep", COLOURS[0])
    by_t = Panel(f"{title}: rates vs threshold", "threshold", "rate")
    ts = [r["threshold"] for r in rows]
    for k, (key, label) in enumerate(
        (("precision", "precision"), ("recall", "recall"), ("fpr", "false-pos. rate"))
    ):
        by_t.line(ts, [r[key] for r in rows], label, COLOURS[k])
    for k, (label, t) in enumerate(marks.items()):
        r = min(rows, key=lambda row, t=t: abs(row["threshold"] - t))
        colour = COLOURS[3 + k % 2] if k < 2 else (0, 0, 0)
        if r["recall"] is not None and r["precision"] is not None:
            pr.mark(r["recall"], r["precision"], label, colour, k)
        by_t.vline(t, label, colour, k)
    save(path, pr, by_t)


def tradeoff_figure(path: Path, table: list[dict], key: str = "gate_threshold") -> None:
    xlabel = key.replace("_", " ")
    ymax = max([0.05] + [max(r["false_stop_rate"], r["budget_exhausted_rate"]) for r in table]) * 1.15
    p = Panel("false stops vs budget exhaustion (share of subtasks)", xlabel, "share", ymax=min(1.0, ymax))
    ts = [r[key] for r in table]
    p.line(ts, [r["false_stop_rate"] for r in table], "false stop", COLOURS[4])
    p.line(ts, [r["budget_exhausted_rate"] for r in table], "budget exhausted", COLOURS[1])
    for r in table:
        p.mark(r[key], r["false_stop_rate"], "", COLOURS[4])
        p.mark(r[key], r["budget_exhausted_rate"], "", COLOURS[1])
    q = Panel("subtask SR and SPL", xlabel, "value")
    q.line(ts, [r["subtask_sr"] for r in table], "subtask SR", COLOURS[2])
    q.line(ts, [r["spl"] for r in table], "SPL", COLOURS[0])
    save(path, p, q)
