"""The rules for what a user gives: close-name suggestions, counts against stated limits, output
paths checked before the work.
"""
