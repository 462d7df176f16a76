"""The search: bisection of the input domain (:mod:`~nnverify.search.engine`, the loop), in parts:

* :mod:`~nnverify.search.compiled`: the property as stacked margin rows, and the sorting of boxes;
* :mod:`~nnverify.search.falsify`: sampling and gradient attacks, each candidate confirmed soundly;
* :mod:`~nnverify.search.split`: along which input a box is cut, and the cut itself (``bisect``);
* :mod:`~nnverify.search.frontier` and :mod:`~nnverify.search.ledger`: the boxes waiting, and the
  volumes decided (the violation rate, the Result);
* :mod:`~nnverify.search.milp`: the exact check of a box; :mod:`~nnverify.search.parallel`: the worker
  processes that bound each batch; :mod:`~nnverify.search.clock`: the time budget.
"""
