"""One real Dask LocalCluster (2 single-threaded worker processes on 127.0.0.1) per session.

Starting it and loading the kernels in its workers costs about 5 s, so every sweep test that
needs a cluster shares this one.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from headmotion.sweep.run import DaskExecutor, local_cluster


@pytest.fixture(scope="session")
def cluster() -> Iterator[DaskExecutor]:
    with local_cluster(2) as executor:
        yield executor
