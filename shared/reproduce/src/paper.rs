//! The paper's figure values, read from the vector data of its PDF
//! (`../shared/seed/figures.md` beside the checkout).

/// Fig. 8: mean average reward over step ranges (start M, end M, value), N = 10.
pub const FIG8: [(f64, f64, f64); 7] = [
    (0.0, 0.2, 0.024),
    (0.4, 0.6, 0.124),
    (0.6, 0.8, 0.314),
    (0.8, 1.0, 0.378),
    (1.0, 1.2, 0.399),
    (1.4, 1.6, 0.418),
    (1.8, 2.0, 0.415),
];

/// Fig. 9: plateau average reward vs α (γ = 0.5, N = 10); the maximum is near 0.06.
pub const FIG9: [(f64, f64); 6] = [
    (0.06, 0.429),
    (0.1, 0.417),
    (0.2, 0.416),
    (0.5, 0.388),
    (0.8, 0.307),
    (1.0, 0.215),
];

/// Fig. 10: plateau average reward vs γ (α = 0.1, N = 10); the maximum is near 0.23.
pub const FIG10: [(f64, f64); 7] = [
    (0.1, 0.346),
    (0.23, 0.432),
    (0.3, 0.426),
    (0.5, 0.420),
    (0.7, 0.422),
    (0.9, 0.400),
    (0.99, 0.341),
];

/// Fig. 11: steps to converge (millions) vs number of objects (α = 0.1, γ = 0.5).
pub const FIG11: [(usize, f64); 10] = [
    (1, 38.0),
    (2, 7.50),
    (3, 4.25),
    (4, 2.60),
    (5, 2.30),
    (6, 2.00),
    (7, 1.90),
    (8, 1.70),
    (9, 1.39),
    (10, 1.20),
];

/// The paper's value at `x`, if it reports one within 1 % of it.
pub fn at(points: &[(f64, f64)], x: f64) -> Option<f64> {
    points
        .iter()
        .find(|(px, _)| (px - x).abs() <= 0.01 * x.abs().max(1e-9))
        .map(|p| p.1)
}
