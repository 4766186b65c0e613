"""The banded Newton-SQP of the PO NLP (services/optimizer/problem.py), the default solver: `solver.py`
(`SqpPathSolver`: the iterations, the starts from each side of the risk rows), `qp.py` (each iteration's QP on
the banded KKT system), `active_set.py` (which bounds and penalty pieces a QP models), `line_search.py` (the ℓ1
merit's backtracking), `starts.py` (the starts past the costliest risk rows) and `nlp.py` (the NLP at an iterate).
"""
