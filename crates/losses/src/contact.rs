//! Contact-event labels for the history encoder's auxiliary head (paper, "Contact-Event Auxiliary Loss").

/// Steps of sustained state that count as "stable".
pub const STABLE_STEPS: usize = 8;
/// Number of contact-event labels (logits of the contact head).
pub const N_CONTACT_LABELS: usize = 6;

/// Names of the six labels, in head order.
pub const CONTACT_LABEL_NAMES: [&str; N_CONTACT_LABELS] =
    ["current", "any", "onset", "release", "stable_contact", "stable_no_contact"];

/// Labels of a binary contact window `s[0..n]` whose last element is the current step:
/// (1) current contact `s[n-1]`; (2) any contact; (3) onset: some 0 -> 1 transition in the
/// window; (4) release: some 1 -> 0 transition; (5) stable contact: `s[n-1] = 1` and the last 8
/// or more steps are all 1; (6) stable no-contact: `s[n-1] = 0` and the last 8 or more are all 0.
/// A window shorter than 8 steps is never stable. An empty window gives all zeros.
pub fn contact_labels(window: &[bool]) -> [bool; N_CONTACT_LABELS] {
    let Some(&current) = window.last() else { return [false; N_CONTACT_LABELS] };
    let any = window.iter().any(|&c| c);
    let onset = window.windows(2).any(|w| !w[0] && w[1]);
    let release = window.windows(2).any(|w| w[0] && !w[1]);
    let tail_stable =
        window.len() >= STABLE_STEPS && window[window.len() - STABLE_STEPS..].iter().all(|&c| c == current);
    [current, any, onset, release, current && tail_stable, !current && tail_stable]
}

/// [`contact_labels`] as 0/1 floats (BCE targets).
pub fn contact_targets(window: &[bool]) -> [f32; N_CONTACT_LABELS] {
    contact_labels(window).map(|b| if b { 1.0 } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `1` = contact, read left (oldest) to right (current).
    fn w(s: &str) -> Vec<bool> {
        s.chars().filter(|c| !c.is_whitespace()).map(|c| c == '1').collect()
    }

    #[test]
    fn table() {
        // window (32 steps)                            cur  any  onset rel  st_c st_nc
        let cases: [(&str, [bool; 6]); 10] = [
            ("00000000 00000000 00000000 00000000", [false, false, false, false, false, true]),
            ("11111111 11111111 11111111 11111111", [true, true, false, false, true, false]),
            ("00000000 00000000 00000000 00000001", [true, true, true, false, false, false]),
            ("00000000 00000000 00000000 01111111", [true, true, true, false, false, false]),
            ("00000000 00000000 00000000 11111111", [true, true, true, false, true, false]),
            ("11111111 11111111 11111111 11111110", [false, true, false, true, false, false]),
            ("11111111 11111111 11111111 00000000", [false, true, false, true, false, true]),
            ("00000000 00000000 11110000 00000000", [false, true, true, true, false, true]),
            ("11111111 11111111 00001111 11111111", [true, true, true, true, true, false]),
            ("10101010 10101010 10101010 10101010", [false, true, true, true, false, false]),
        ];
        for (s, want) in cases {
            assert_eq!(contact_labels(&w(s)), want, "window {s}");
        }
    }

    #[test]
    fn edges() {
        // Contact from the first step: no onset inside the window.
        assert!(!contact_labels(&w("1111"))[2]);
        // Shorter than 8 steps: never stable.
        assert_eq!(contact_labels(&w("1111111")), [true, true, false, false, false, false]);
        assert_eq!(contact_labels(&[]), [false; 6]);
        assert_eq!(contact_targets(&w("01")), [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    }
}
