"""NetworkWorker: the network of a learned estimator in a spawned process gives the motions
of the network in this process; its errors come back as EliotError; reset and close."""

from __future__ import annotations

import numpy as np
import pytest

from eliot_lo.errors import EliotError
from eliot_lo.odometry.learned import EliotConfig, EliotPredictor
from eliot_lo.odometry.worker import NetworkWorker

from _helpers_street import street_drive


@pytest.fixture(scope="module")
def scans():
    return street_drive(4)[1]


def test_the_worker_gives_the_motions_of_the_network_here(weights, scans):
    cfg = EliotConfig(weights=weights, num_threads=1)
    here = EliotPredictor(cfg)
    prepared = [here.prepare(s) for s in scans]
    ref = here.motions(prepared[:1]) + here.motions(prepared[1:3]) + here.motions(prepared[3:])
    worker = NetworkWorker(cfg, threads=1)
    calls = [worker.submit(prepared[:1]), worker.submit(prepared[1:3]), worker.submit(prepared[3:])]  # all in flight
    got = calls[2].result() and (calls[0].result() + calls[1].result() + calls[2].result())
    assert got[0] is None and ref[0] is None
    np.testing.assert_allclose(np.stack(got[1:]), np.stack(ref[1:]), rtol=0, atol=1e-12)
    worker.reset()  # a new sequence: the first scan only starts the chain again
    assert worker.submit(prepared[:2]).result()[0] is None
    worker.close()
    assert not worker.alive


def test_errors_come_back_as_eliot_errors(weights, tmp_path, scans):
    with pytest.raises(EliotError, match="weights not found"):
        NetworkWorker(EliotConfig(weights=tmp_path / "none.safetensors"))
    worker = NetworkWorker(EliotConfig(weights=weights, num_threads=1))
    with pytest.raises(EliotError, match="TypeError: can't convert"):
        worker.submit([np.array(["abc"])]).result()  # not a prepared scan
    with pytest.raises(EliotError, match=r"ELiOT expects points \[B, N, 4\]"):
        worker.submit([np.zeros((3, 0), np.float32)]).result()  # an EliotError keeps its message
    assert worker.alive  # the process survives a bad call
    bad, good = worker.submit([np.array(["abc"])]), worker.submit([np.zeros((4096, 4), np.float32)])
    assert good.result() == [None]  # receives bad's answer on the way; one call's error is its own
    with pytest.raises(EliotError, match="TypeError"):
        bad.result()
    worker._process.kill()
    worker._process.wait()
    with pytest.raises(EliotError, match="ended unexpectedly"):
        worker.submit([np.zeros((5, 7), np.float32)]).result()
