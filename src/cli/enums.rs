//! The command line's names for the solvers' choices. Solver files know nothing of clap:
//! each enum here mirrors one of theirs variant for variant, converts into it, and
//! serialises as it does (so a flag and its config key take the same words).

macro_rules! mirror {
    ($(#[$m:meta])* $name:ident => $target:path { $($(#[$vm:meta])* $v:ident),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
        pub enum $name {
            $($(#[$vm])* $v),+
        }

        impl From<$name> for $target {
            fn from(x: $name) -> Self {
                use $target as T;
                match x {
                    $($name::$v => T::$v),+
                }
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                <$target>::from(*self).serialize(s)
            }
        }
    };
}

mirror! {
    /// `--laplacian`.
    Laplacian => crate::upres::laplacian::LaplacianKind {
        /// Affine tangent-plane fit and weighted second differences, Eq. 2.15 (the paper's
        /// operator; stable up to the Nyquist limit).
        Affine,
        /// Quadratic least-squares fit, `Δ = 2h20 + 2h02` (§2.4.3; more accurate on smooth
        /// fields, unstable near the Nyquist limit, Figure 2.7).
        Quadratic,
        /// Eq. 2.15 plus the first-order Laplace–Beltrami correction of Appendix 2.8.2.
        LaplaceBeltrami,
    }
}

mirror! {
    /// `--model`.
    Model => crate::upres::wrinkle::Model {
        /// Surface waves (§2.4, Algorithm 2.2).
        Waves,
        /// Viscous wrinkles (§2.C, Eqs. 2.27–2.28), advected with the surface.
        Wrinkles,
    }
}

mirror! {
    /// `--solver`.
    Solver => crate::decompose::solve::SolverKind {
        /// Over-relaxed Jacobi with clamping and blur-gradient start (the thesis, Alg. 4.1).
        Jacobi,
        /// Linear blending between the two nearest planes (needs depth).
        Linear,
        /// Fourier-domain projected gradient (the Narain et al. baseline).
        Narain,
        /// ADMM with exact per-frequency solves (beyond the paper; fastest to converge).
        Admm,
    }
}

mirror! {
    /// `--conv`.
    Conv => crate::decompose::solve::ConvChoice {
        Auto,
        Direct,
        Fft,
    }
}

mirror! {
    /// `--format`.
    Format => crate::decompose::params::OutputFormat {
        Png,
        Exr,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    /// Every flag value is the word the config file takes for the same choice.
    fn same_words<E: ValueEnum + serde::Serialize>() {
        for v in E::value_variants() {
            let flag = v.to_possible_value().unwrap().get_name().to_string();
            assert_eq!(serde_json::to_value(v).unwrap(), flag);
        }
    }

    #[test]
    fn flag_values_serialise_as_the_solver_enums() {
        same_words::<Laplacian>();
        same_words::<Model>();
        same_words::<Solver>();
        same_words::<Conv>();
        same_words::<Format>();
    }
}
