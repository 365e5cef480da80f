//! The Stage 2 variants: TacWAM, the paper's staged ablations and the baselines, each as a mask,
//! a history switch, a stream set and a loss set (paper appendix "Ablation Training
//! Protocol").

use std::fmt;
use std::str::FromStr;

use agt_mask::Variant as Mask;

/// What a variant trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage2Variant {
    /// Full TacWAM: AGT mask, tactile history, every loss term.
    Tacwam,
    /// History removed (`c_tac = 0`, no history encoder, no contact loss), AGT mask.
    WoHistory,
    /// `WoHistory` with actions also reading `T1:H` (Attn-AT).
    WoHistoryAttnAt,
    /// `WoHistoryAttnAt` plus bidirectional video/tactile future exchange (Attn-VT).
    WoHistoryAttnVt,
    /// FastWAM: video + action, no tactile stream.
    FastWam,
    /// A visuo-tactile WAM: actions read `T0:H`, no history, no decoded-tactile consistency.
    VtWam,
    /// A VLA: the anchors and actions only, no future prediction streams.
    Vla,
}

/// Which Stage 2 loss terms a variant optimizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LossSet {
    /// Video flow matching on frames `1:`.
    pub video: bool,
    /// Action flow matching.
    pub action: bool,
    /// Tactile-latent flow matching on `T1:H`.
    pub tactile_latent: bool,
    /// Decoded tactile consistency through the frozen `R_tac`.
    pub tactile_decoded: bool,
    /// Contact-event BCE on the history head.
    pub contact: bool,
}

impl Stage2Variant {
    /// Every variant, in the order tables list them.
    pub const ALL: [Stage2Variant; 7] = [
        Stage2Variant::Vla,
        Stage2Variant::FastWam,
        Stage2Variant::VtWam,
        Stage2Variant::Tacwam,
        Stage2Variant::WoHistory,
        Stage2Variant::WoHistoryAttnAt,
        Stage2Variant::WoHistoryAttnVt,
    ];

    /// Config and command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Stage2Variant::Tacwam => "tacwam",
            Stage2Variant::WoHistory => "wo_history",
            Stage2Variant::WoHistoryAttnAt => "wo_history_attn_at",
            Stage2Variant::WoHistoryAttnVt => "wo_history_attn_vt",
            Stage2Variant::FastWam => "fast_wam",
            Stage2Variant::VtWam => "vt_wam",
            Stage2Variant::Vla => "vla",
        }
    }

    /// The attention mask.
    pub fn mask(self) -> Mask {
        match self {
            Stage2Variant::Tacwam | Stage2Variant::WoHistory => Mask::Agt,
            Stage2Variant::WoHistoryAttnAt => Mask::AttnAt,
            Stage2Variant::WoHistoryAttnVt => Mask::AttnVt,
            Stage2Variant::FastWam => Mask::FastWam,
            Stage2Variant::VtWam => Mask::VtWam,
            Stage2Variant::Vla => Mask::Vla,
        }
    }

    /// Whether the history encoder runs (otherwise `c_tac = 0`).
    pub fn uses_history(self) -> bool {
        self == Stage2Variant::Tacwam
    }

    /// Whether the model has the tactile stream.
    pub fn has_tactile(self) -> bool {
        self.mask().has_tactile()
    }

    /// The loss terms.
    pub fn losses(self) -> LossSet {
        let tactile = self.has_tactile();
        LossSet {
            video: self.mask().has_video_future(),
            action: true,
            tactile_latent: tactile,
            tactile_decoded: tactile && self != Stage2Variant::VtWam,
            contact: self.uses_history(),
        }
    }

    /// Whether deployment can use the action-only fast path (actions read only the anchors).
    pub fn fast_path(self) -> bool {
        !matches!(self.mask(), Mask::AttnAt | Mask::AttnVt | Mask::VtWam)
    }
}

impl fmt::Display for Stage2Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is none of the Stage 2 variants.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown variant {name:?}; expected one of {}", Stage2Variant::ALL.map(|v| v.name()).join(", "))]
pub struct UnknownVariant {
    /// The name given.
    pub name: String,
}

impl FromStr for Stage2Variant {
    type Err = UnknownVariant;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL.into_iter().find(|v| v.name() == s.trim()).ok_or_else(|| UnknownVariant { name: s.into() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_variant_has_its_mask_history_and_losses() {
        use Stage2Variant::*;
        let all = LossSet { video: true, action: true, tactile_latent: true, tactile_decoded: true, contact: true };
        assert_eq!((Tacwam.mask(), Tacwam.uses_history(), Tacwam.losses()), (Mask::Agt, true, all));
        let no_contact = LossSet { contact: false, ..all };
        for (v, m) in [(WoHistory, Mask::Agt), (WoHistoryAttnAt, Mask::AttnAt), (WoHistoryAttnVt, Mask::AttnVt)] {
            assert_eq!((v.mask(), v.uses_history(), v.losses()), (m, false, no_contact), "{v}");
        }
        let video_action =
            LossSet { video: true, action: true, tactile_latent: false, tactile_decoded: false, contact: false };
        assert_eq!((FastWam.mask(), FastWam.has_tactile(), FastWam.losses()), (Mask::FastWam, false, video_action));
        assert_eq!(VtWam.losses(), LossSet { tactile_decoded: false, ..no_contact });
        assert_eq!(Vla.losses(), LossSet { video: false, ..video_action });
        assert!(Tacwam.fast_path() && FastWam.fast_path() && Vla.fast_path() && WoHistory.fast_path());
        assert!(!WoHistoryAttnAt.fast_path() && !WoHistoryAttnVt.fast_path() && !VtWam.fast_path());
    }

    #[test]
    fn names_round_trip() {
        for v in Stage2Variant::ALL {
            assert_eq!(v.name().parse::<Stage2Variant>().unwrap(), v);
        }
        let err = "tac_wam".parse::<Stage2Variant>().unwrap_err();
        assert_eq!(err.name, "tac_wam");
        assert!(err.to_string().contains("tacwam"), "{err}");
    }
}
