import numpy as np
import pytest

import omnijax as oj


def test_paper_coefficients():
    # The coefficients of the Sect. 4 parameters, computed by hand (docs/decisions.md lists them).
    c = oj.coefficients(oj.RobotParams())
    np.testing.assert_allclose(
        [c.a1, c.a2, c.a3, c.b1, c.b2], [-2.4085e-4, 0.151422, -6.4946e-5, 0.328750, 0.498030], rtol=1e-4
    )
    np.testing.assert_allclose(c.A, [c.a1, c.a1, c.a3])


@pytest.mark.parametrize("layout, b13", [("printed", "b2"), ("symmetric", "b1")])
def test_input_matrix_layouts(layout, b13):
    c = oj.coefficients(oj.RobotParams(), layout)
    s3 = np.sqrt(3.0)
    expected = np.array([[-c.b1, -c.b1, 2 * getattr(c, b13)], [s3 * c.b1, -s3 * c.b1, 0.0], [c.b2, c.b2, c.b2]])
    np.testing.assert_allclose(c.B, expected)
    np.testing.assert_allclose(c.B_inv @ c.B, np.eye(3), atol=1e-12)


def test_unknown_layout_rejected():
    with pytest.raises(ValueError, match="input_matrix"):
        oj.coefficients(oj.RobotParams(), "mirrored")


def test_mass_changes_translation_not_rotation_friction():
    heavy = oj.coefficients(oj.RobotParams(m=12.0))
    base = oj.coefficients(oj.RobotParams())
    assert heavy.b1 < base.b1 and heavy.a2 > base.a2
    np.testing.assert_allclose(heavy.b2, base.b2)
