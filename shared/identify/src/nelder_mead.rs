//! Nelder–Mead minimisation: the fits' losses replay a world with kinks (stick-slip,
//! backlash, a Huber loss), so a derivative-free simplex, restarted from its optimum.

/// Minimises `f` from `start` with initial simplex sizes `scale`, for at most `iters`
/// iterations or until the simplex is smaller than 1e-5 in every coordinate.
pub(crate) fn minimise(
    f: &mut impl FnMut(&[f64]) -> f64,
    start: &[f64],
    scale: &[f64],
    iters: usize,
) -> Vec<f64> {
    let n = start.len();
    let mut simplex: Vec<(Vec<f64>, f64)> = (0..=n)
        .map(|i| {
            let mut p = start.to_vec();
            if i > 0 {
                p[i - 1] += scale[i - 1];
            }
            let v = f(&p);
            (p, v)
        })
        .collect();
    let lerp = |a: &[f64], b: &[f64], t: f64| -> Vec<f64> {
        a.iter().zip(b).map(|(a, b)| a + t * (b - a)).collect()
    };
    for _ in 0..iters {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let size = simplex[1..]
            .iter()
            .flat_map(|(p, _)| p.iter().zip(&simplex[0].0).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        if size < 1e-5 {
            break;
        }
        let mut centroid = vec![0.0; n];
        for (p, _) in &simplex[..n] {
            for j in 0..n {
                centroid[j] += p[j] / n as f64;
            }
        }
        let worst = simplex[n].clone();
        let reflected = lerp(&centroid, &worst.0, -1.0);
        let fr = f(&reflected);
        if fr < simplex[0].1 {
            let expanded = lerp(&centroid, &worst.0, -2.0);
            let fe = f(&expanded);
            simplex[n] = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < simplex[n - 1].1 {
            simplex[n] = (reflected, fr);
        } else {
            let contracted = lerp(&centroid, &worst.0, 0.5);
            let fc = f(&contracted);
            if fc < worst.1 {
                simplex[n] = (contracted, fc);
            } else {
                let best = simplex[0].0.clone();
                for s in &mut simplex[1..] {
                    s.0 = lerp(&best, &s.0, 0.5);
                    s.1 = f(&s.0);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex.swap_remove(0).0
}

#[cfg(test)]
mod tests {
    #[test]
    fn finds_the_minimum_of_a_skewed_bowl() {
        let mut f = |v: &[f64]| {
            (v[0] - 1.0).powi(2) + 10.0 * (v[1] + 2.0).powi(2) + (v[0] * v[1] + 2.0).abs()
        };
        let m = super::minimise(&mut f, &[0.0, 0.0], &[0.5, 0.5], 2000);
        assert!(
            (m[0] - 1.0).abs() < 1e-3 && (m[1] + 2.0).abs() < 1e-3,
            "{m:?}"
        );
    }
}
