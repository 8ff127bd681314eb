"""The tests' ROS domains: the shares of parallel workers are disjoint and cover the range."""

from __future__ import annotations

from tests import domains


def test_workers_draw_from_disjoint_shares_that_cover_the_range():
    lo, hi = domains.DOMAIN_RANGE
    for count in (1, 2, 3):
        shares = [set(domains.share(k, count)) for k in range(count)]
        assert all(a.isdisjoint(b) for i, a in enumerate(shares) for b in shares[i + 1:])
        assert set().union(*shares) == set(range(lo, hi + 1))


def test_the_worker_comes_from_the_xdist_environment(monkeypatch):
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw1")
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    assert domains._worker() == (1, 2)
    monkeypatch.delenv("PYTEST_XDIST_WORKER")
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT")
    assert domains._worker() == (0, 1)  # without xdist: the whole range


def test_fresh_domain_walks_this_workers_share_without_repeats():
    index, count = domains._worker()
    mine = set(domains.share(index, count))
    drawn = [domains.fresh_domain() for _ in range(len(mine))]
    assert set(drawn) == mine  # a full cycle: every domain of the share once, none of another worker's
