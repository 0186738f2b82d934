"""Shape fidelity: :mod:`~freeshell_fab.fidelity.predict` simulates the hot bath before printing,
:mod:`~freeshell_fab.fidelity.tolerances` repeats it over simulated prints with the tolerances of
real printing (will every connector close?), :mod:`~freeshell_fab.fidelity.evaluate` measures a
scan of the heated shell against its target."""
