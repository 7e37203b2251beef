"""Pure functions: the GDDF band and MGDDF's margins, viability under acceleration limits, hand
paths, the compiled kernels of the step's formulas.
"""
