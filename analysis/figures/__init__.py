"""Every figure granbeam draws, in one place (PNG, labelled axes with units, no display).

- ``base``: the pyplot import without a display, ``save`` (the one writer of a PNG), ``finish``
  (every figure function ends in it: a path writes the PNG, None returns the open Figure) and
  axis helpers (plain scaled tick labels instead of matplotlib's offset labels).
- ``response``: one simulation (``granbeam simulate --plot``) and the convergence of a
  Lyapunov exponent (``granbeam lyapunov --plot``).
- ``route``: the route to chaos of docs/route-to-chaos.md: bifurcation diagrams (figures 3-4,
  ``bifurcation.png``), typical responses (figure 5), thresholds against q (figure 6).
- ``melnikov``: the unperturbed phase portrait with the heteroclinic orbit (figure 2,
  ``granbeam melnikov --plot``) and the threshold maps (figure 9, ``granbeam melnikov-map``).
- ``replay``: the figures of a replayed rig log (``granbeam analyze --report``).

The numbers come from the modules that compute them (``granbeam.analysis.thresholds``,
``granbeam.analysis.melnikov``, ``granbeam.analysis.replay.levels``, ...); this package only draws, except
where a figure needs a continuation of a stored state (figure 5), which it asks of
``granbeam.analysis.thresholds``. A new figure goes into the module of its command.
"""
