//! Text context (the paper encodes prompts with umT5; this project takes them through a trait): a [`TextEncoder`] turns prompts into `[B, L, text_dim]`
//! embeddings. Two implementations: [`PrecomputedText`] (embeddings computed elsewhere, e.g. by
//! umT5, brought in as safetensors keyed by prompt) and [`BuiltinTextEncoder`] (a word tokenizer
//! with a learned embedding table, enough for the simulator's fixed prompts).

use std::collections::HashMap;

use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};
use safetensors::SafeTensors;

/// Why prompts could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum TextError {
    /// A prompt has no precomputed embedding.
    #[error("no embedding for prompt {prompt:?}; known prompts: {known}")]
    Unknown {
        /// The prompt.
        prompt: String,
        /// The prompts that have one.
        known: String,
    },
    /// The embeddings file is not valid safetensors.
    #[error("text embeddings: not a safetensors file: {0}")]
    File(#[source] safetensors::SafeTensorError),
    /// The embeddings file is valid safetensors but its tensors do not form embeddings.
    #[error("text embeddings: {0}")]
    Format(String),
}

/// Prompts to context embeddings.
pub trait TextEncoder {
    /// Embedding width.
    fn text_dim(&self) -> usize;
    /// `[prompts.len(), L, text_dim]`.
    fn encode(&self, prompts: &[&str], device: &Device) -> Result<Tensor<3>, TextError>;
}

/// Embeddings computed outside (one `[L, text_dim]` f32 tensor per prompt, the tensor's name
/// being the prompt), all of one length.
#[derive(Clone, Debug)]
pub struct PrecomputedText {
    map: HashMap<String, Vec<f32>>,
    len: usize,
    dim: usize,
}

impl PrecomputedText {
    /// Reads a safetensors file's bytes.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, TextError> {
        let st = SafeTensors::deserialize(bytes).map_err(TextError::File)?;
        let mut map = HashMap::new();
        let mut shape: Option<Vec<usize>> = None;
        for (name, v) in st.tensors() {
            let values = tensor_values::f32_values(v.dtype(), v.data());
            let Some(values) = values.filter(|_| v.shape().len() == 2) else {
                return Err(TextError::Format(format!(
                    "{name:?}: expected an f32 [L, text_dim] tensor, got {:?} {:?}",
                    v.dtype(),
                    v.shape()
                )));
            };
            match &shape {
                Some(s) if s.as_slice() != v.shape() => {
                    return Err(TextError::Format(format!("{name:?}: shape {:?} differs from {s:?}", v.shape())));
                }
                None => shape = Some(v.shape().to_vec()),
                _ => {}
            }
            map.insert(name, values);
        }
        let s = shape.ok_or_else(|| TextError::Format("no embeddings".into()))?;
        Ok(Self { map, len: s[0], dim: s[1] })
    }
}

impl TextEncoder for PrecomputedText {
    fn text_dim(&self) -> usize {
        self.dim
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<Tensor<3>, TextError> {
        let mut out = Vec::with_capacity(prompts.len() * self.len * self.dim);
        for p in prompts {
            let v = self.map.get(*p).ok_or_else(|| {
                let mut known: Vec<&String> = self.map.keys().collect();
                known.sort();
                TextError::Unknown { prompt: (*p).into(), known: format!("{known:?}") }
            })?;
            out.extend_from_slice(v);
        }
        Ok(Tensor::from_data(TensorData::new(out, [prompts.len(), self.len, self.dim]), device))
    }
}

/// Token id of padding.
pub const PAD: i64 = 0;

/// Lower-cases `prompt`, splits it into alphanumeric words and hashes each (FNV-1a) into
/// `1..vocab`; pads with [`PAD`] or truncates to `len`.
pub fn tokenize(prompt: &str, vocab: usize, len: usize) -> Vec<i64> {
    let buckets = vocab.saturating_sub(1).max(1) as u64;
    let mut ids: Vec<i64> = prompt
        .to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| {
            let h = w.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
            1 + (h % buckets) as i64
        })
        .take(len)
        .collect();
    ids.resize(len, PAD);
    ids
}

/// A word tokenizer and a learned embedding table (trained with Stage 2).
#[derive(Module, Debug)]
pub struct BuiltinTextEncoder {
    /// `[vocab, text_dim]`.
    pub table: Embedding,
    #[module(skip)]
    len: usize,
}

impl BuiltinTextEncoder {
    /// A table of `vocab` entries of width `text_dim`, prompts padded to `len` tokens.
    pub fn new(vocab: usize, text_dim: usize, len: usize, device: &Device) -> Self {
        Self { table: EmbeddingConfig::new(vocab, text_dim).init(device), len }
    }

    /// Context length.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the context is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl TextEncoder for BuiltinTextEncoder {
    fn text_dim(&self) -> usize {
        self.table.weight.dims()[1]
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<Tensor<3>, TextError> {
        let vocab = self.table.weight.dims()[0];
        let ids: Vec<i64> = prompts.iter().flat_map(|p| tokenize(p, vocab, self.len)).collect();
        let ids = Tensor::<2, Int>::from_data(TensorData::new(ids, [prompts.len(), self.len]), device);
        Ok(self.table.forward(ids))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokenizer_is_stable_padded_and_case_blind() {
        let a = tokenize("Grasp the CHIP, place it.", 1024, 8);
        assert_eq!(a.len(), 8);
        assert_eq!(&a[5..], &[PAD; 3]);
        assert_eq!(a, tokenize("grasp the chip place it", 1024, 8));
        assert!(a[..5].iter().all(|&t| (1..1024).contains(&t)));
        assert_ne!(tokenize("wipe the board", 1024, 8), a);
        assert_eq!(tokenize("a b c d e f g h i j", 1024, 4).len(), 4, "truncated");
    }

    #[test]
    fn builtin_encoder_shapes() {
        let device = Device::flex();
        let e = BuiltinTextEncoder::new(512, 64, 16, &device);
        let t = e.encode(&["grasp the chip", "twirl two pens"], &device).unwrap();
        assert_eq!(t.dims(), [2, 16, 64]);
    }

    #[test]
    fn precomputed_embeddings_and_unknown_prompts() {
        let data: Vec<u8> = (0..12).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![3, 4], &data).unwrap();
        let bytes = safetensors::serialize(vec![("wipe the board", view)], None).unwrap();
        let p = PrecomputedText::from_safetensors(&bytes).unwrap();
        let device = Device::flex();
        let t = p.encode(&["wipe the board"], &device).unwrap();
        assert_eq!(t.dims(), [1, 3, 4]);
        let e = p.encode(&["grasp"], &device).unwrap_err().to_string();
        assert!(e.contains("\"grasp\"") && e.contains("wipe the board"), "{e}");
        assert!(PrecomputedText::from_safetensors(b"junk").is_err());
    }
}
