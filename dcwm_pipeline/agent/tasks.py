"""The tasks a multi-task agent knows: its task vocabulary (ids in embedding order, their sizes, how many training
transitions each had) and the size of the learned task embedding. A single-task agent has none."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from dcwm_pipeline.data import schema
from dcwm_pipeline.errors import DcwmError

MAX_TASKS = 10_000


@dataclass(frozen=True)
class TaskEntry:
    id: str
    obs_dim: int
    act_dim: int
    transitions: int = 0  # pretraining transitions of this task (0: added later, e.g. at fine-tuning)


@dataclass(frozen=True)
class TaskVocabulary:
    """Row i of the task embedding is task `entries[i]`; the order never changes, a new task is appended."""

    entries: tuple[TaskEntry, ...]
    embedding_dim: int

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(e.id for e in self.entries)

    def __len__(self) -> int:
        return len(self.entries)

    def __contains__(self, task: object) -> bool:
        return task in self.ids

    def index(self, task: str) -> int:
        if task not in self.ids:
            raise DcwmError(f"{task} is not one of the agent's {len(self)} tasks ({_listed(self.ids)})")
        return self.ids.index(task)

    def with_task(self, task: str, obs_dim: int, act_dim: int) -> TaskVocabulary:
        """This vocabulary with `task` appended (no pretraining transitions of it)."""
        return replace(self, entries=(*self.entries, TaskEntry(task, obs_dim, act_dim, 0)))

    def to_dict(self) -> dict[str, Any]:
        return {
            "embedding_dim": self.embedding_dim,
            "vocabulary": [
                {"id": e.id, "obs_dim": e.obs_dim, "act_dim": e.act_dim, "transitions": e.transitions}
                for e in self.entries
            ],
        }

    @classmethod
    def from_dict(cls, value: Any, where: str, obs_dim: int, act_dim: int) -> TaskVocabulary:
        """A checkpoint's record, every field checked; each task has the checkpoint's sizes (no padding)."""
        value = schema.mapping(value, f"{where} tasks")
        dim = schema.integer(value.get("embedding_dim"), f"{where} tasks.embedding_dim", 1, 4096)
        rows = value.get("vocabulary")
        if not isinstance(rows, list) or not 1 <= len(rows) <= MAX_TASKS:
            raise DcwmError(f"{where} tasks.vocabulary must be a list of 1 to {MAX_TASKS} tasks")
        entries = []
        for i, row in enumerate(rows):
            row = schema.mapping(row, f"{where} tasks.vocabulary[{i}]")
            entry = TaskEntry(
                schema.text(row.get("id"), f"{where} tasks.vocabulary[{i}].id"),
                schema.integer(row.get("obs_dim"), f"{where} tasks.vocabulary[{i}].obs_dim", 1),
                schema.integer(row.get("act_dim"), f"{where} tasks.vocabulary[{i}].act_dim", 1),
                schema.integer(row.get("transitions", 0), f"{where} tasks.vocabulary[{i}].transitions", 0),
            )
            if (entry.obs_dim, entry.act_dim) != (obs_dim, act_dim):
                raise DcwmError(
                    f"{where} tasks.vocabulary[{i}] ({entry.id}) has sizes (obs {entry.obs_dim}, action "
                    f"{entry.act_dim}), the agent (obs {obs_dim}, action {act_dim})"
                )
            entries.append(entry)
        if len({e.id for e in entries}) != len(entries):
            raise DcwmError(f"{where} tasks.vocabulary names a task twice")
        return cls(tuple(entries), dim)


def _listed(ids: tuple[str, ...], limit: int = 5) -> str:
    return ", ".join(ids[:limit]) + (f", … ({len(ids) - limit} more)" if len(ids) > limit else "")
