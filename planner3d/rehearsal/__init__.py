"""Rehearsal on recorded cases: a trainee picks and plans, and is scored against the ground truth.

- ``scoring``: the score of one attempt (miss at target and entry, angle error, time, picks), pure.
- ``history``: every attempt kept in a local SQLite file, with the history per trainee and case.
"""
