"""How sure we are: profile-likelihood 95 % intervals of magnitudes and positions.

- :mod:`.intervals` — magnitude intervals under the friction cone;
- :mod:`.positions` — arclength intervals of estimated contact positions.
"""
