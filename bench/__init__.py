"""FunCanon's benchmarks, each run as `python -m bench.<name>` (or `funcanon bench tables|serve|gateway`). A run
writes under `out/bench/<name>/` unless told `--record`; then under `bench/results/<name>/`, the latest recorded
run of that benchmark, stamped with its commit and machine (`bench.stamp`), which the docs quote. Earlier runs the
docs still cite lie in `bench/results/archive/` (its INDEX.md says what each one is)."""
