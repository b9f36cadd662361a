"""`foldquad bench rebuild` (foldquad/bench/rebuild.py), short: 2 builds per setting."""

from __future__ import annotations

from foldquad.bench.rebuild import run_bench


def test_the_rebuild_bench_times_both_settings_piece_by_piece(capsys):
    r = run_bench(builds=2)
    out = capsys.readouterr().out
    assert "default pool / one thread" in out
    # the one-thread child really ran at one BLAS thread (numpy's and scipy's OpenBLAS)
    assert r["one_thread"]["blas_threads"] and set(r["one_thread"]["blas_threads"]) == {1}
    for label in ("default_pool", "one_thread"):
        # attitude: one condensed QP per formation (X, H, Y, T), then the set-up; position: 2
        assert r[label]["attitude"]["pieces_per_build"] == 5
        assert r[label]["position"]["pieces_per_build"] == 2
        for mpc in ("attitude", "position"):
            f = r[label][mpc]
            # a piece is part of a build: never longer than the longest whole build
            assert 0.0 < f["piece_p50_ms"] <= f["piece_max_ms"] <= f["whole_max_ms"]
            assert f["whole_p50_ms"] <= f["whole_max_ms"]
