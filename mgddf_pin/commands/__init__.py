"""The command line and what it draws: mgddf's sub-commands, the study's figures, the replay page,
sweeps, the benchmark.
"""
