//! Number formatting exactly like C++ `std::cout << value` with default flags: `%g` with
//! precision 6 (6 significant digits, trailing zeros and a trailing point removed, scientific
//! notation when the exponent is < −4 or >= 6, exponent with sign and at least two digits).
//! A `float` is promoted to `double` first, so [`cpp_cout_f32`] formats the exact f32 value.

/// C++ `std::cout << (double)v` with default stream state.
pub fn cpp_cout_f64(v: f64) -> String {
    const P: i32 = 6;
    if v.is_nan() {
        return if v.is_sign_negative() {
            "-nan".into()
        } else {
            "nan".into()
        };
    }
    if v.is_infinite() {
        return if v < 0.0 { "-inf".into() } else { "inf".into() };
    }
    if v == 0.0 {
        return if v.is_sign_negative() {
            "-0".into()
        } else {
            "0".into()
        };
    }
    // The exponent after rounding to P significant digits decides the style (C99 %g rule).
    let e_form = format!("{:.*e}", (P - 1) as usize, v);
    let (mant, exp) = match e_form.split_once('e') {
        Some(x) => x,
        None => return e_form,
    };
    let x: i32 = exp.parse().unwrap_or(0);
    if !(-4..P).contains(&x) {
        let mant = strip_zeros(mant);
        let sign = if x < 0 { '-' } else { '+' };
        format!("{mant}e{sign}{:02}", x.abs())
    } else {
        let decimals = (P - 1 - x).max(0) as usize;
        strip_zeros(&format!("{v:.decimals$}")).to_string()
    }
}

/// C++ `std::cout << v` for a `float` (promoted to double, then `%g`).
pub fn cpp_cout_f32(v: f32) -> String {
    cpp_cout_f64(v as f64)
}

fn strip_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_printf_g_semantics() {
        let cases: &[(f64, &str)] = &[
            (0.942422, "0.942422"),
            (1.0, "1"),
            (0.0, "0"),
            (1e-5, "1e-05"),
            (0.0001, "0.0001"),
            (0.00012345678, "0.000123457"),
            (123456.0, "123456"),
            (1234567.0, "1.23457e+06"),
            (999999.5, "1e+06"),
            (0.9999995, "1"),
            (0.5, "0.5"),
            (0.01, "0.01"),
            (0.1, "0.1"),
            (0.2, "0.2"),
            (-2.5, "-2.5"),
            (1e100, "1e+100"),
            (3.0e-300, "3e-300"),
            (0.90873, "0.90873"),
            (0.0009999995, "0.001"),
            (100.0, "100"),
            (f64::INFINITY, "inf"),
            (f64::NEG_INFINITY, "-inf"),
            (f64::NAN, "nan"),
        ];
        for &(v, want) in cases {
            assert_eq!(cpp_cout_f64(v), want, "value {v:e}");
        }
    }

    #[test]
    fn float_values_print_like_the_official_binary() {
        // f32 tolerances and scores as the official binary prints them
        assert_eq!(cpp_cout_f32(0.01f32), "0.01");
        assert_eq!(cpp_cout_f32(0.02f32), "0.02");
        assert_eq!(cpp_cout_f32(0.05f32), "0.05");
        assert_eq!(cpp_cout_f32(0.942422f32), "0.942422");
        assert_eq!(cpp_cout_f32(0.92527f32), "0.92527");
        assert_eq!(cpp_cout_f32(1.0f32), "1");
        assert_eq!(cpp_cout_f32(1e-5f32), "1e-05");
        // 0.1f is 0.100000001490116..., still "0.1" at 6 digits
        assert_eq!(cpp_cout_f32(0.1f32), "0.1");
    }
}
