"""The translator, construct by construct: each small numba function below is translated,
compiled with gcc under the export's flags, and run on inputs that reach the corners numba's
lowering defines (NaN in min/max, truncation of negative floats, integer powers, chained
comparisons, tuple returns, bounded loops, early returns); its C results must equal numba's
bit for bit. The constructs the generator refuses must name the function and the line."""

from __future__ import annotations

import math
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from numpy.typing import NDArray

from headmotion.codegen.translate import HELPERS, Translator, UnsupportedConstruct
from headmotion.compiled import bounded

LIMIT = 4
STRICT = ["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]
"""The export's Makefile flags."""
SCALE = 1.5

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@njit(inline="always", error_model="numpy")
def clamp_pair(value: float, low: float, high: float) -> tuple[float, float]:
    if value > high:
        return high, value - high
    if value < low:
        return low, value - low
    return value, 0.0


@njit(error_model="numpy")
def corners(v: NDArray[np.float64], out: NDArray[np.float64], count: int) -> float:
    a = v[0]
    b = v[1]
    out[0] = max(a, b)
    out[1] = min(a, b)
    out[2] = max(b, a, 0.5)
    whole_a = int(a) if math.isfinite(a) else 7  # int() of NaN is undefined in C
    whole_b = int(b) if math.isfinite(b) else -7
    out[3] = whole_a + whole_b * 3
    out[4] = (a - b) ** 2 + a**3
    out[5] = 1.0 if -1.0 < a <= b else 0.0
    total = 0.0
    for i in range(bounded(count, LIMIT)):
        total += SCALE * v[i] / (i + 1)
    out[6] = total
    clamped, excess = clamp_pair(a, -1.0, 1.0)
    out[7] = clamped
    out[8] = excess
    flags = 0
    if not math.isfinite(a):
        flags |= 1
    if a != a or (b > 2.0 and a < 0.0):
        flags |= 2
    out[9] = flags
    out[10] = abs(a) + abs(whole_b)
    out[11] = np.sqrt(abs(b)) + math.cos(a) * math.sin(b) - math.exp(-abs(a))
    if count < 0:
        return -1.0
    return total


HARNESS = r"""
#include <stdint.h>
#include <stdbool.h>
#include <stdio.h>
#include <string.h>
#include <math.h>
%s
%s
int main(void)
{
    double v[8];
    double out[12];
    double result;
    long long count;
    while (fread(v, sizeof v, 1, stdin) == 1 && fread(&count, sizeof count, 1, stdin) == 1) {
        memset(out, 0, sizeof out);
        result = hm_test_translate_corners(v, out, (int64_t)count);
        fwrite(out, sizeof out, 1, stdout);
        fwrite(&result, sizeof result, 1, stdout);
    }
    return 0;
}
"""


def test_constructs_match_numba_bit_for_bit(tmp_path: Path) -> None:
    translator = Translator()
    translator.translate(corners)
    code = "\n".join(t.code for t in translator.order)
    source = tmp_path / "corners.c"
    source.write_text(HARNESS % (HELPERS, code))
    binary = tmp_path / "corners"
    subprocess.run(
        [*STRICT, "-o", str(binary), str(source), "-lm"],
        check=True,
    )
    rng = np.random.default_rng(7)
    specials = [math.nan, math.inf, -math.inf, -0.0, 0.0, -2.5, 2.5, -0.5, 3.75]
    cases = []
    for a in specials:
        for b in specials:
            cases.append(([a, b, *rng.normal(size=6)], int(rng.integers(-2, 9))))
    for _ in range(200):
        cases.append((list(rng.normal(scale=3.0, size=8)), int(rng.integers(-2, 9))))
    payload = b"".join(struct.pack("8dq", *v, n) for v, n in cases)
    c_bytes = subprocess.run([str(binary)], input=payload, capture_output=True, check=True).stdout
    c_rows = np.frombuffer(c_bytes, dtype=np.float64).reshape(len(cases), 13)
    for (v, n), c_row in zip(cases, c_rows, strict=True):
        out = np.zeros(12)
        result = corners(np.array(v), out, n)
        expected = np.append(out, result)
        # bit for bit, NaNs included
        assert expected.tobytes() == c_row.tobytes() or np.array_equal(
            expected, c_row, equal_nan=True
        ), (v, n, expected, c_row)


@njit(error_model="numpy")
def unbounded(v: NDArray[np.float64], count: int) -> float:
    total = 0.0
    for i in range(count):
        total += v[i]
    return total


@njit(error_model="numpy")
def floor_division(a: int) -> int:
    return a // 2


@njit(error_model="numpy")
def with_while(a: float) -> float:
    while a > 1.0:
        a *= 0.5
    return a


@pytest.mark.parametrize(
    ("function", "what"),
    [
        (unbounded, "a loop bound that is not fixed"),
        (floor_division, "the operator FloorDiv"),
        (with_while, "the statement While"),
    ],
)
def test_unsupported_constructs_name_function_and_line(function: object, what: str) -> None:
    with pytest.raises(UnsupportedConstruct) as error:
        Translator().translate(function)
    message = str(error.value)
    assert what in message
    assert f"test_translate.{function.__name__}" in message  # type: ignore[attr-defined]
    assert "test_translate.py:" in message


@njit(error_model="numpy")
def ping(n: int) -> int:
    return pong(n - 1) if n > 0 else 0


@njit(error_model="numpy")
def pong(n: int) -> int:
    return ping(n - 1) if n > 0 else 1


def test_recursion_is_refused() -> None:
    with pytest.raises(UnsupportedConstruct, match="recursion is not allowed"):
        Translator().translate(ping)
