"""Learning from demonstration: record or load a demo, fit dLDS units to it (Algorithm 1,
beside Eq. 6's least squares), write and draw the fit. Imports env/, maths/ and below.
"""
