# The machine numerics the bundled recordings were made with (tools/check_recordings.py
# --write-numerics, run by `make recordings`). Regenerated here, they give the same
# bytes; anywhere, the same decoded values within 1e-12 (docs/recordings.md).
openblas_cores: [SkylakeX]
numba_cpu: rocketlake
numpy: 2.2.6
scipy: 1.15.3
numba: 0.61.2
