//! The Stage 2 network: the tri-modal generator, `E_hist` with its contact head (variants with
//! history) and the built-in prompt table. The frozen Stage 1 modules stay outside it.

use burn::module::Module;
use burn::tensor::Device;
use history::{HistoryConfig, HistoryEncoder};
use mot_generator::config::MotConfig;
use mot_generator::model::MotModel;
use mot_generator::text::BuiltinTextEncoder;

use crate::variant::Stage2Variant;

/// Vocabulary of the built-in text table.
pub const TEXT_VOCAB: usize = 1024;

/// What Stage 2 trains and a Stage 2 checkpoint stores.
#[derive(Module, Debug)]
pub struct Stage2Model {
    /// The generator.
    pub mot: MotModel,
    /// `E_hist` with its contact head (variants with history).
    pub history: Option<HistoryEncoder>,
    /// The prompt embedding table.
    pub text: BuiltinTextEncoder,
}

impl Stage2Model {
    /// Fresh weights for `variant` at `cfg`'s widths, prompts of `text_len` tokens. Variants
    /// without touch drop the tactile expert.
    pub fn new(cfg: MotConfig, variant: Stage2Variant, text_len: usize, device: &Device) -> Self {
        let cfg = if variant.has_tactile() { cfg } else { cfg.without_tactile() };
        Self {
            mot: MotModel::new(cfg, device),
            history: variant.uses_history().then(|| HistoryConfig::paper().init(device)),
            text: BuiltinTextEncoder::new(TEXT_VOCAB, cfg.text_dim, text_len, device),
        }
    }
}
