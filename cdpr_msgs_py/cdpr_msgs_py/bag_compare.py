"""
Compare two bags by their decoded values, not their bytes.

Both bags are read with ``rosbags``' ``AnyReader`` (each with the message
definitions stored in it, strict CDR decoder) and compared topic by topic and
message by message in recorded order: the same topics and types, the same
number of messages, the same log times, and every field equal, floating-point
fields within ``tolerance`` (absolute, relative above 1 in magnitude:
``|a - b| <= tolerance * max(1, |a|)``), everything else (integers, strings,
stamps, names) exactly.

Floating-point results differ in their last bits between CPUs (BLAS kernels
chosen per CPU, compiled code), so a regenerated recording can decode to the
same values within 1e-12 while its bytes (and its zstd chunks) differ.

Usage::

    from cdpr_msgs_py.bag_compare import compare_bags
    result = compare_bags('recordings/run.mcap', '/tmp/run.mcap', tolerance=1e-12)
    assert not result.differences, result.differences
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
import math
import os
from pathlib import Path

#: Differences listed at most (the count is always complete).
DIFFERENCE_LIMIT = 20


@dataclass
class Comparison:
    """The outcome of :func:`compare_bags` or :func:`compare_values`."""

    tolerance: float
    #: messages compared (bags) or 0 (plain values)
    messages: int = 0
    #: number of values found different (all of them, not only those listed)
    count: int = 0
    #: the first :data:`DIFFERENCE_LIMIT` differences, each a line naming topic, index, field
    differences: list = field(default_factory=list)
    #: largest scaled float difference |a - b| / max(1, |a|) and where it is
    largest: float = 0.0
    largest_at: str = ''

    def add(self, where: str, text: str) -> None:
        self.count += 1
        if len(self.differences) < DIFFERENCE_LIMIT:
            self.differences.append(f'{where}: {text}')

    def floats(self, where: str, expected, actual) -> None:
        import numpy as np
        a = np.asarray(expected, dtype=float)
        b = np.asarray(actual, dtype=float)
        if a.shape != b.shape:
            self.add(where, f'shape {a.shape} != {b.shape}')
            return
        if a.size == 0:
            return
        same_nan = np.isnan(a) & np.isnan(b)
        with np.errstate(invalid='ignore'):
            scaled = np.where(same_nan | (a == b), 0.0,
                              np.abs(a - b) / np.maximum(1.0, np.abs(a)))
        scaled = np.where(np.isnan(scaled), np.inf, scaled)
        k = int(np.argmax(scaled))
        if scaled.flat[k] > self.largest:
            self.largest = float(scaled.flat[k])
            self.largest_at = where + (f'[{k}]' if a.ndim else '')
        for j in np.flatnonzero(scaled > self.tolerance):
            self.add(where + (f'[{j}]' if a.ndim else ''),
                     f'{float(a.flat[j])!r} != {float(b.flat[j])!r} (|a - b| / max(1, |a|) = '
                     f'{scaled.flat[j]:.3g} > {self.tolerance:g})')

    def values(self, where: str, expected, actual) -> None:
        """Compare two decoded messages, dataclasses, dicts, lists, arrays or scalars."""
        import numpy as np
        if is_dataclass(expected) and not isinstance(expected, type):
            if type(actual).__name__ != type(expected).__name__:
                self.add(where, f'type {type(expected).__name__} != {type(actual).__name__}')
                return
            for f in fields(expected):
                self.values(f'{where}.{f.name}', getattr(expected, f.name),
                            getattr(actual, f.name, None))
        elif isinstance(expected, dict):
            if not isinstance(actual, dict) or set(expected) != set(actual):
                self.add(where, f'keys {sorted(expected)} != '
                                f'{sorted(actual) if isinstance(actual, dict) else actual!r}')
                return
            for key in expected:
                self.values(f'{where}.{key}', expected[key], actual[key])
        elif isinstance(expected, np.ndarray) and expected.dtype.kind == 'f' or \
                isinstance(expected, float):
            if isinstance(actual, (float, int, np.ndarray)) and not isinstance(actual, bool):
                self.floats(where, expected, actual)
            else:
                self.add(where, f'{expected!r} != {actual!r}')
        elif isinstance(expected, np.ndarray):
            if not (isinstance(actual, np.ndarray) and np.array_equal(expected, actual)):
                self.add(where, f'{expected!r} != {actual!r}')
        elif isinstance(expected, (list, tuple)):
            if not isinstance(actual, (list, tuple)) or len(actual) != len(expected):
                got = len(actual) if isinstance(actual, (list, tuple)) else repr(actual)
                self.add(where, f'length {len(expected)} != {got}')
                return
            if expected and all(isinstance(v, float) for v in expected) and \
                    all(isinstance(v, (float, int)) for v in actual):
                self.floats(where, expected, actual)
                return
            for k, (a, b) in enumerate(zip(expected, actual)):
                self.values(f'{where}[{k}]', a, b)
        elif expected != actual or type(expected) is not type(actual):
            self.add(where, f'{expected!r} != {actual!r}')


def compare_values(expected, actual, tolerance: float = 1e-12, where: str = '') -> Comparison:
    """Compare plain values (e.g. two loaded YAML documents) as :func:`compare_bags` does."""
    result = Comparison(tolerance=tolerance)
    result.values(where or 'value', expected, actual)
    return result


def _decoded(path: Path) -> dict:
    """{topic: (type name, [(log time, decoded message), ...])} in recorded order."""
    from rosbags.highlevel import AnyReader
    out: dict = {}
    with AnyReader([path]) as reader:
        for connection, log_time, raw in reader.messages():
            entry = out.setdefault(connection.topic, (connection.msgtype, []))
            entry[1].append((int(log_time), reader.deserialize(raw, connection.msgtype)))
    return out


def compare_bags(expected: str | os.PathLike, actual: str | os.PathLike,
                 tolerance: float = 1e-12) -> Comparison:
    """
    Compare two bags (a single .mcap / .db3 file or a bag directory) by decoded values.

    Returns a :class:`Comparison`; ``differences`` is empty when they agree.
    Raises whatever ``rosbags`` raises for an unreadable bag.
    """
    if not (tolerance >= 0.0 and math.isfinite(tolerance)):
        raise ValueError(f'tolerance must be finite and >= 0, not {tolerance!r}')
    a, b = _decoded(Path(expected)), _decoded(Path(actual))
    result = Comparison(tolerance=tolerance)
    if set(a) != set(b):
        result.add('topics', f'{sorted(a)} != {sorted(b)}')
    for topic in sorted(set(a) & set(b)):
        (type_a, msgs_a), (type_b, msgs_b) = a[topic], b[topic]
        if type_a != type_b:
            result.add(topic, f'type {type_a} != {type_b}')
            continue
        if len(msgs_a) != len(msgs_b):
            result.add(topic, f'{len(msgs_a)} messages != {len(msgs_b)}')
        for k, ((t_a, m_a), (t_b, m_b)) in enumerate(zip(msgs_a, msgs_b)):
            if t_a != t_b:
                result.add(f'{topic}[{k}]', f'log time {t_a} != {t_b}')
            result.values(f'{topic}[{k}]', m_a, m_b)
            result.messages += 1
    return result
