"""Options of ``igavox info`` that its command line needs without importing numba."""

#: Above this many elements ``info`` samples det J at the element corners only by
#: default (the centre sample doubles the per-frame cost on 100k-element models).
CENTRE_SAMPLE_LIMIT = 20_000
#: ``certify="auto"`` certifies every frame up to this many Bézier elements x
#: frames (the heart demo: 162 x 200), else as many evenly spaced frames as fit
#: (at least frame 0): the certified check costs ~0.1 ms per element that its
#: cheap screen cannot settle (most tricubic Hermite elements), so the aorta's
#: 161 frames of 101,136 elements would take ~60 s, against info's 10 s.
CERTIFY_BUDGET = 50_000
CERTIFY_CHOICES = ("auto", "all", "first")
