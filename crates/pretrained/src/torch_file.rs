//! Writes small PyTorch checkpoints the way `torch.save` lays them out (a zip archive with
//! `archive/data.pkl`, a protocol-2 pickle whose tensors are `torch._utils._rebuild_tensor_v2`
//! calls over persistent storages `archive/data/<n>`, plus `byteorder` and `version`), so
//! tests can check code that reads `.pt` / `.pth` files without PyTorch. Test support only
//! (feature `test-support`): nothing a robot runs writes pickles.

use std::io::Write;
use std::path::Path;

use zip::write::SimpleFileOptions;

/// A value of the pickled object tree.
#[derive(Clone, Debug)]
pub enum Value {
    /// A dense, contiguous CPU tensor; `data` is converted to `dtype` on writing.
    Tensor {
        /// Element type on disk.
        dtype: TorchDtype,
        /// Extents.
        shape: Vec<usize>,
        /// Row-major values.
        data: Vec<f32>,
    },
    /// `collections.OrderedDict`, as `state_dict()` returns.
    StateDict(Vec<(String, Value)>),
    /// A plain `dict`.
    Dict(Vec<(String, Value)>),
    /// `list`.
    List(Vec<Value>),
    /// `int` (32-bit range).
    Int(i32),
    /// `float`.
    Float(f64),
    /// `str`.
    Str(String),
    /// `bool`.
    Bool(bool),
}

/// Tensor element types of the written storages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TorchDtype {
    /// `torch.float32` (`FloatStorage`).
    F32,
    /// `torch.bfloat16` (`BFloat16Storage`).
    BF16,
    /// `torch.float16` (`HalfStorage`).
    F16,
}

impl TorchDtype {
    fn storage(self) -> &'static str {
        match self {
            Self::F32 => "FloatStorage",
            Self::BF16 => "BFloat16Storage",
            Self::F16 => "HalfStorage",
        }
    }

    fn bytes(self, data: &[f32]) -> Vec<u8> {
        match self {
            Self::F32 => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Self::BF16 => data.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect(),
            Self::F16 => data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect(),
        }
    }
}

/// A tensor value of f32 elements.
pub fn tensor(shape: &[usize], data: Vec<f32>) -> Value {
    Value::Tensor { dtype: TorchDtype::F32, shape: shape.to_vec(), data }
}

struct Pickler {
    out: Vec<u8>,
    storages: Vec<Vec<u8>>,
}

impl Pickler {
    fn global(&mut self, module: &str, name: &str) {
        self.out.push(b'c');
        self.out.extend_from_slice(module.as_bytes());
        self.out.push(b'\n');
        self.out.extend_from_slice(name.as_bytes());
        self.out.push(b'\n');
    }

    fn str(&mut self, s: &str) {
        self.out.push(b'X');
        self.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
    }

    fn int(&mut self, v: i64) {
        match i32::try_from(v) {
            Ok(v) => {
                self.out.push(b'J');
                self.out.extend_from_slice(&v.to_le_bytes());
            }
            Err(_) => {
                // LONG1: little-endian two's complement, 8 bytes.
                self.out.extend_from_slice(&[0x8a, 8]);
                self.out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }

    fn tuple_of_ints(&mut self, v: &[i64]) {
        self.out.push(b'(');
        for x in v {
            self.int(*x);
        }
        self.out.push(b't');
    }

    fn items(&mut self, items: &[(String, Value)]) {
        self.out.push(b'(');
        for (k, v) in items {
            self.str(k);
            self.value(v);
        }
        self.out.push(b'u');
    }

    fn value(&mut self, v: &Value) {
        match v {
            Value::Tensor { dtype, shape, data } => {
                let key = self.storages.len();
                self.storages.push(dtype.bytes(data));
                let numel: usize = shape.iter().product();
                let mut strides = vec![1i64; shape.len()];
                for i in (0..shape.len().saturating_sub(1)).rev() {
                    strides[i] = strides[i + 1] * shape[i + 1] as i64;
                }
                self.global("torch._utils", "_rebuild_tensor_v2");
                self.out.push(b'(');
                // The persistent id: ('storage', torch.<Type>Storage, key, location, numel).
                self.out.push(b'(');
                self.str("storage");
                self.global("torch", dtype.storage());
                self.str(&key.to_string());
                self.str("cpu");
                self.int(numel as i64);
                self.out.push(b't');
                self.out.push(b'Q');
                self.int(0);
                self.tuple_of_ints(&shape.iter().map(|&s| s as i64).collect::<Vec<_>>());
                self.tuple_of_ints(&strides);
                self.out.push(0x89);
                self.global("collections", "OrderedDict");
                self.out.extend_from_slice(b")R");
                self.out.extend_from_slice(b"tR");
            }
            Value::StateDict(items) => {
                self.global("collections", "OrderedDict");
                self.out.extend_from_slice(b")R");
                self.items(items);
            }
            Value::Dict(items) => {
                self.out.push(b'}');
                self.items(items);
            }
            Value::List(items) => {
                self.out.extend_from_slice(b"](");
                for x in items {
                    self.value(x);
                }
                self.out.push(b'e');
            }
            Value::Int(i) => self.int(i64::from(*i)),
            Value::Float(f) => {
                self.out.push(b'G');
                self.out.extend_from_slice(&f.to_be_bytes());
            }
            Value::Str(s) => self.str(s),
            Value::Bool(b) => self.out.push(if *b { 0x88 } else { 0x89 }),
        }
    }
}

/// Writes `root` to `path` as `torch.save(root, path)` would (zip container, storages stored
/// uncompressed).
pub fn write(path: &Path, root: &Value) -> std::io::Result<()> {
    let mut p = Pickler { out: vec![0x80, 2], storages: Vec::new() };
    p.value(root);
    p.out.push(b'.');
    let prefix = path.file_stem().and_then(|s| s.to_str()).unwrap_or("archive").to_string();
    let mut zip = zip::ZipWriter::new(std::fs::File::create(path)?);
    let opts = SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut entry = |name: String, bytes: &[u8]| -> std::io::Result<()> {
        zip.start_file(name, opts).map_err(std::io::Error::other)?;
        zip.write_all(bytes)
    };
    entry(format!("{prefix}/data.pkl"), &p.out)?;
    entry(format!("{prefix}/byteorder"), b"little")?;
    for (i, s) in p.storages.iter().enumerate() {
        entry(format!("{prefix}/data/{i}"), s)?;
    }
    entry(format!("{prefix}/version"), b"3\n")?;
    zip.finish().map_err(std::io::Error::other)?;
    Ok(())
}
