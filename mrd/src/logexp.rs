//! paramz's Logexp transform `theta = log(1 + e^x)`, the identity above 36: how a positive
//! parameter appears to the optimiser.
const LIM: f64 = 36.0;

/// Optimiser value -> parameter.
pub fn forward(x: f64) -> f64 {
    if x > LIM {
        x
    } else {
        x.clamp(-f64::MAX.ln(), LIM).exp().ln_1p()
    }
}

/// Parameter -> optimiser value.
pub fn inverse(theta: f64) -> f64 {
    if theta > LIM {
        theta
    } else {
        theta.exp_m1().ln()
    }
}

/// `d theta / d x` written in terms of theta (paramz's `gradfactor`).
pub fn grad_factor(theta: f64) -> f64 {
    if theta > LIM {
        1.0
    } else {
        -(-theta).exp_m1()
    }
}

#[cfg(test)]
mod tests {
    /// `Mrd::set_optimizer_array` relies on this: no finite optimiser value gives a
    /// parameter that is zero, negative or infinite.
    #[test]
    fn every_finite_value_maps_to_a_finite_positive_parameter() {
        let xs = [
            -f64::MAX,
            -1e300,
            -800.0,
            -709.0,
            -36.0,
            0.0,
            36.0,
            36.5,
            f64::MAX,
        ];
        for x in xs {
            let theta = super::forward(x);
            assert!(theta > 0.0 && theta.is_finite(), "{x} -> {theta}");
        }
    }
}
