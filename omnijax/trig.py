"""sin and cos for the rollout's hot loop, vectorisable by XLA.

XLA's CPU backend calls the C library's scalar `sinf`/`cosf`/`sincos` once per element for
`jnp.sin`/`jnp.cos`; the polynomial below is plain multiply-adds that XLA vectorises and fuses.
Cody-Waite reduction by pi/2 in three parts, then the Cephes minimax polynomials on
[-pi/4, pi/4]. Measured against float64 libm: float32 <= 1.6 ulp for |x| < 60 (absolute error
< 1e-7 up to |x| = 1e4, where the relative error of the reduction grows), float64 <= 2 ulp
(absolute 2.2e-16) for |x| < 1e4; non-finite x gives NaN. The rollout's arguments (a heading,
a disturbance phase freq * t + phase) are far inside that range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_TWO_OVER_PI = 0.63661977236758134308
# pi/2 = P1 + P2 + P3, P1 and P2 with trailing zero bits so that j * P1, j * P2 are exact.
_P32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_P64 = (1.57079625129699707031e00, 7.54978941586159635336e-8, 5.39030285815811905290e-15)
_SIN32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_SIN64 = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
_COS64 = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)


def _horner(z, coeffs):
    p = jnp.asarray(coeffs[0], z.dtype)
    for c in coeffs[1:]:
        p = p * z + c
    return p


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x) by range reduction and polynomials, in x's floating dtype (see the module
    docstring); its derivative is (cos x, -sin x) dx."""
    x = jnp.asarray(x)
    f64 = x.dtype == jnp.float64
    p1, p2, p3 = _P64 if f64 else _P32
    j = jnp.round(x * _TWO_OVER_PI)
    r = ((x - j * p1) - j * p2) - j * p3
    z = r * r
    s = r + r * z * _horner(z, _SIN64 if f64 else _SIN32)
    c = (1.0 - 0.5 * z) + z * z * _horner(z, _COS64 if f64 else _COS32)
    n = jnp.where(jnp.isfinite(j), j, 0.0).astype(jnp.int32)
    odd = (n & 1) == 1
    sin_x = jnp.where(odd, c, s)
    cos_x = jnp.where(odd, s, c)
    sin_x = jnp.where((n & 2) == 2, -sin_x, sin_x)
    cos_x = jnp.where(((n + 1) & 2) == 2, -cos_x, cos_x)
    return sin_x, cos_x


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def cos(x):
    """cos x, the second half of `sincos`."""
    return sincos(x)[1]
