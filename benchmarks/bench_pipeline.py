"""Time and score the trained ``cpu`` profile: ``make bench`` (see :mod:`transdiff.bench`).

Run: ``python benchmarks/bench_pipeline.py [--repeats 5] [--sizes 320x240,640x480] [--num-inference-steps 2,5,10,20]``; writes
``outputs/bench/<stamp>/REPORT.md`` with the time per stage, peak memory, the targets, accuracy, ablation and grasp
tables and figures.
"""

from transdiff.bench import main

if __name__ == "__main__":
    main()
