"""The model files shipped inside the package, by name, as ``models/index.json`` lists them.

Reading the index needs no torch (the command line lists the names in its help);
:func:`pfnets.localization.model.write_model_index` writes it from the files
themselves, and a test holds the two equal. Open a shipped model with
:func:`pfnets.localization.open_model`.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from pfnets.errors import ModelFileError

__all__ = [
    "ShippedModel",
    "shipped_models",
    "shipped_names",
    "shipped_dir",
    "INDEX_FILE",
    "card_generation",
    "card_metrics",
    "shipped_summary",
    "shipped_table",
]

#: The shipped models' folder inside the package, and its index (what each file is).
_SHIPPED = "models"
INDEX_FILE = "index.json"


@dataclass(frozen=True)
class ShippedModel:
    """One model file shipped inside the package, as its index records it.

    Attributes:
        name: the name usable wherever a model path is (the file's stem).
        kind: the registered kind of the file's model.
        sensors: the dataset sensors it reads.
        config: the file's model config (a dict, as stored).
    """

    name: str
    kind: str
    sensors: tuple[str, ...]
    config: Mapping[str, Any]

    @property
    def path(self) -> Path:
        """The model file."""
        return shipped_dir() / f"{self.name}.pt"

    @property
    def card(self) -> Path:
        """The model card (Markdown) beside the file."""
        return shipped_dir() / f"{self.name}.md"


def shipped_dir() -> Path:
    """The folder of the shipped model files inside the package."""
    return Path(str(resources.files("pfnets") / _SHIPPED))


def shipped_models() -> dict[str, ShippedModel]:
    """The shipped models by name, from the package's ``models/index.json``."""
    index = shipped_dir() / INDEX_FILE
    try:
        rows = json.loads(index.read_text())
    except (OSError, ValueError) as e:
        raise ModelFileError(f"{index}: the shipped models' index is unreadable ({e})") from None
    return {
        name: ShippedModel(name, row["kind"], tuple(row["sensors"]), row["config"])
        for name, row in sorted(rows.items())
    }


def shipped_names() -> tuple[str, ...]:
    """The shipped models' names, sorted."""
    return tuple(shipped_models())


#: "generator gen4" in a card (possibly broken over a line): the first is the training data's.
_GENERATION = re.compile(r"generator\s+(gen\d+)")


def card_generation(text: str) -> str | None:
    """The house generator of a model card's training data (``gen4``): its first
    "generator genN" mention; None when the card names none."""
    found = _GENERATION.search(text)
    return found.group(1) if found else None


def card_metrics(text: str) -> dict[str, dict[str, float | None]]:
    """A model card's test-metrics table by task: the model's ``rmse_cm`` and
    ``success_percent`` and Odometry-NF's (``odometry_nf_rmse_cm``,
    ``odometry_nf_success_percent``), each None where the card shows none.

    The table is the card's Markdown table whose header begins ``| task |``; the
    model's columns are the first "RMSE (cm)" and "success (%)" columns not of
    Odometry-NF (the cards head them "RMSE (cm)" or "PF-net RMSE (cm)").
    """
    lines = [line.strip() for line in text.splitlines()]
    start = next((i for i, line in enumerate(lines) if line.startswith("| task |")), None)
    if start is None:
        return {}
    header = _cells(lines[start])
    columns = {
        "rmse_cm": _column(header, "RMSE (cm)", odometry=False),
        "success_percent": _column(header, "success (%)", odometry=False),
        "odometry_nf_rmse_cm": _column(header, "RMSE (cm)", odometry=True),
        "odometry_nf_success_percent": _column(header, "success (%)", odometry=True),
    }
    table = {}
    # The rows after the header and its |---| line, up to the first line of no table.
    for line in itertools.takewhile(lambda line: line.startswith("|"), lines[start + 2 :]):
        row = _cells(line)
        table[row[0]] = {key: _number(row, i) for key, i in columns.items()}
    return table


def _column(header: list[str], label: str, odometry: bool) -> int | None:
    """The first column of ``header`` ending in ``label``, of Odometry-NF or not."""
    matches = (
        i
        for i, cell in enumerate(header)
        if cell.endswith(label) and cell.startswith("Odometry-NF") == odometry
    )
    return next(matches, None)


def _cells(line: str) -> list[str]:
    """The cells of a Markdown table row."""
    return [cell.strip() for cell in line.strip("|").split("|")]


def _number(row: list[str], index: int | None) -> float | None:
    """The number in ``row[index]`` (None: no such column, or no number there)."""
    try:
        return None if index is None else float(row[index].replace(",", ""))
    except (IndexError, ValueError):
        return None


def shipped_summary() -> list[dict[str, Any]]:
    """One row per shipped model, what ``pfnets models`` lists: ``name``, ``kind``,
    ``sensors``, ``generation`` (of its training houses) and from its card's test
    metrics ``tracking_rmse_cm`` and ``one_room_success_percent`` (None where the card
    has none)."""
    rows = []
    for model in shipped_models().values():
        text = model.card.read_text() if model.card.exists() else ""
        metrics = card_metrics(text)
        rows.append(
            {
                "name": model.name,
                "kind": model.kind,
                "sensors": list(model.sensors),
                "generation": card_generation(text),
                "tracking_rmse_cm": metrics.get("tracking", {}).get("rmse_cm"),
                "one_room_success_percent": metrics.get("one-room", {}).get("success_percent"),
            }
        )
    return rows


#: The columns of :func:`shipped_table`: heading and :func:`shipped_summary`'s key.
_TABLE = (
    ("name", "name"),
    ("kind", "kind"),
    ("sensor", "sensors"),
    ("generation", "generation"),
    ("tracking RMSE (cm)", "tracking_rmse_cm"),
    ("one-room success (%)", "one_room_success_percent"),
)


def shipped_table() -> list[str]:
    """:func:`shipped_summary` as lines of aligned columns (``-``: the card has no figure)."""

    def cell(value: Any) -> str:
        if isinstance(value, list):
            return ",".join(value)
        return "-" if value is None else str(value)

    rows = [[head for head, _ in _TABLE]]
    rows += [[cell(row[key]) for _, key in _TABLE] for row in shipped_summary()]
    widths = [max(len(row[i]) for row in rows) for i in range(len(_TABLE))]
    return [
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows
    ]
