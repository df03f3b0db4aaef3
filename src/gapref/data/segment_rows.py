"""The segments table of the preference store: each stored segment's arrays, exact to the
dtype, and the true returns a query's two segments hold (for judging labels, never for
learning). Written through the store's file and lock
(:class:`gapref.data.store.PreferenceStore` owns one :class:`Segments` as ``store.segments``
and answers its calls under the same names).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np

from gapref.data.sqlite_file import StoreFile, from_blob, insert_row, to_blob
from gapref.types import Segment


class Segments:
    """The stored segments of one store (reached as ``store.segments``)."""

    def __init__(self, file: StoreFile, lock: threading.Lock) -> None:
        self._file, self._lock = file, lock

    def add_segments(self, segments: Sequence[Segment]) -> list[int]:
        """Store ``segments`` in one transaction and return their ids, in order.

        Raises:
            ValueError: if a segment's length differs from the segments already stored
                (training stacks them into ``[N, H, ...]`` arrays).
        """
        with self._lock, self._file.transaction() as conn:
            row = conn.execute("SELECT length FROM segments LIMIT 1").fetchone()
            length = int(row[0]) if row else (segments[0].length if segments else 0)
            ids = []
            for seg in segments:
                if seg.length != length:
                    raise ValueError(
                        f"segment length {seg.length} is not accepted; this store holds "
                        f"segments of length {length}."
                    )
                ids.append(
                    insert_row(
                        conn,
                        "INSERT INTO segments(start_step, env_index, length, obs, act, true_reward,"
                        " sim_state, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (
                            int(seg.start_step),
                            int(seg.env_index),
                            seg.length,
                            to_blob(seg.obs),
                            to_blob(seg.act),
                            to_blob(seg.true_reward),
                            to_blob(seg.sim_state),
                            time.time(),
                        ),
                    )
                )
            return ids

    def segment(self, segment_id: int) -> Segment:
        """Return the stored segment, with its arrays' exact dtypes and shapes."""
        with self._lock:
            row = self._file.conn.execute(
                "SELECT obs, act, true_reward, sim_state, start_step, env_index FROM segments"
                " WHERE id = ?",
                (int(segment_id),),
            ).fetchone()
        if row is None:
            raise KeyError(f"segment id {segment_id} is not in the store {self._file.path}.")
        obs, act, true_reward, sim_state = (from_blob(blob) for blob in row[:4])
        return Segment(obs, act, true_reward, sim_state, int(row[4]), int(row[5]))

    def true_return_differences(self, query_ids: Sequence[int]) -> np.ndarray:
        """The true return of each query's first segment minus its second's, ``[N]``
        float64: for judging labels against the env's reward (evaluation only; the learner
        never reads it)."""
        sql = (
            "SELECT s1.true_reward, s2.true_reward FROM queries q JOIN segments s1 ON"
            " s1.id = q.seg1 JOIN segments s2 ON s2.id = q.seg2 WHERE q.id = ?"
        )
        out = np.empty(len(query_ids), np.float64)
        with self._lock:
            for i, query_id in enumerate(query_ids):
                row = self._file.conn.execute(sql, (int(query_id),)).fetchone()
                if row is None:
                    raise KeyError(f"query id {query_id} is not in the store {self._file.path}.")
                out[i] = float(from_blob(row[0]).sum()) - float(from_blob(row[1]).sum())
        return out
