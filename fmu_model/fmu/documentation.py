"""documentation/index.html of the native FMUs (FMI 2.0 and 3.0): what the model is, its
variables with units, ranges and start values (from ``interface``, the build's start
values), how to drive it (the ramp from rest), and the errors it gives. The text
follows docs/fmu.md."""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import Any

from .interface import DEFAULT_COMMUNICATION_STEP, DEFAULT_STOP_TIME, MODEL_NAME, VARIABLES
from .model_description import DESCRIPTION, format_value

_MODEL = """
<p>A steel beam buried in granular media (glass beads), pinned at both ends and driven by a
point force F_d at <code>drive_position</code>. The beads act on the beam as a softening
Duffing load (linear stiffness k_L, cubic stiffness k_N &lt; 0) and an inertia-viscous load
beta_0 D<sup>q</sup> w, a Caputo derivative of fractional order 1 &lt; q &lt; 2. The beam is
projected on one Galerkin mode (<code>mode</code>) or on modes 1 .. N coupled by the cubic
load (<code>modes</code> = N, up to 5). Each communication step is one run of granbeam's fast
solver: the trapezoidal rule with the fractional memory as a sum of exponentials, built at
initialization for the order and the internal step. The FMU is that solver in C99 (libc and
libm only); its sources are in <code>sources/</code>.</p>
<p>Outputs are states at the end of each step (no direct feedthrough from F_d, which is
held over the step). The softening load has a potential well: driven hard enough, the beam
leaves it (<code>escaped</code> becomes true and the run stops).</p>
"""

_DRIVING = """
<h2>Driving it from rest</h2>
<p>The FMU starts from rest. A sine drive switched on at full level from rest overshoots:
levels that keep a running beam inside the well (as on the route to chaos, period 1, 2, 4,
then chaos) throw a beam at rest over the saddle in the first period. Ramp the amplitude up
from 0 to the first level over a few hundred forcing periods (granbeam's continuation uses
8 steps of 50 periods each, shrinking towards the first level), then change levels with
the beam running. The internal sine source (<code>source.F0</code>, <code>source.frequency</code>,
tunable, phase continuous) adds to F_d; it is 0 N (off) unless the build set it.</p>
"""

_ERRORS = """
<h2>Errors</h2>
<ul>
<li>A value out of range, NaN or infinite, a fixed parameter set after initialization, an
output set, a wrong value reference, a NULL array, a call the state machine does not allow:
an error status and a message naming the variable, the value and the allowed range. A set of
several values is all or nothing. The instance is then in the error state: reset it, restore
a state saved before, or free it.</li>
<li>A step past the stop time of the experiment, or (with no stop time) a step of more than
10<sup>6</sup> internal steps (2.4 s at the default internal step): refused at once with an error naming the times.</li>
<li>A step below <code>solver.min_step</code> (internal_step / escape_refinement) or from a
time that is not the FMU's: discarded, nothing changed.</li>
<li>An escape: <code>escaped</code> true, finite outputs (the last state), the step ends
(FMI 2.0: fmi2Discard; FMI 3.0: terminateSimulation, and an early return at the escape time
where the importer allowed early return).</li>
</ul>
"""


def _range(variable) -> str:
    low, high = variable.minimum, variable.maximum
    if low is None and high is None:
        return ""
    text = lambda x: format_value(variable.kind, x)  # noqa: E731
    if low is not None and high is not None:
        return f"{text(low)} .. {text(high)}"
    return f"&ge; {text(low)}" if low is not None else f"&le; {text(high)}"


def documentation_html(start_values: Mapping[str, Any], fmi_version: str) -> str:
    """index.html for an FMU of ``fmi_version`` ("2.0" or "3.0") whose settable variables start at ``start_values``."""
    rows = []
    for variable in VARIABLES:
        start = start_values.get(variable.name)
        rows.append("<tr>" + "".join(f"<td>{cell}</td>" for cell in (
            f"<code>{html.escape(variable.name)}</code>", variable.kind.value, variable.role.causality,
            variable.role.variability, html.escape(variable.unit or ""), _range(variable),
            "" if start is None else html.escape(format_value(variable.kind, start)),
            html.escape(variable.description))) + "</tr>")
    arrays = ("" if fmi_version.startswith("2") else
              "<p>In FMI 3.0 <code>gauge_positions</code> and <code>strain</code> are arrays of 3 (one "
              "value reference each, the first of the rows below); the other variables are scalars.</p>")
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{MODEL_NAME} (FMI {fmi_version} co-simulation)</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}td,th{{border:1px solid #ccc;padding:2px 6px;
vertical-align:top}}table{{border-collapse:collapse}}</style></head>
<body>
<h1>{MODEL_NAME}: FMI {fmi_version} co-simulation FMU of granbeam</h1>
<p>{html.escape(DESCRIPTION)}.</p>
{_MODEL}
<h2>Variables (SI units)</h2>
<p>Ranges are inclusive, as FMI's min and max: an open bound is written as the nearest double inside it
(1 &lt; load.order &lt; 2 is 1.0000000000000002 .. 1.9999999999999998; &gt; 0 is &ge; 5e-324). Positions
must also lie on the beam (checked at the end of initialization). Default experiment: 0 .. {DEFAULT_STOP_TIME!r} s,
communication step {DEFAULT_COMMUNICATION_STEP!r} s (20 kHz).</p>
{arrays}
<table>
<tr><th>name</th><th>type</th><th>causality</th><th>variability</th><th>unit</th><th>range</th><th>start</th>
<th>description</th></tr>
{chr(10).join(rows)}
</table>
{_DRIVING}
{_ERRORS}
</body>
</html>
"""
