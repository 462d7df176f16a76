"""The search: bisection of the input domain, falsification, bookkeeping of volumes, the exact
check of a box (MILP) and the worker processes that bound each batch."""
