//! Parquet tables as flat columns: reading any nesting of (fixed-size or variable) lists down to
//! numbers, and building the column types LeRobot writes (fixed-size lists for vectors, nested
//! lists with the `datasets` extension metadata for grids).

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::error::LeRobotError;

/// The numbers of one column, flattened (rows one after another).
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    /// float32 values (kept exact).
    F32(Vec<f32>),
    /// float64 values.
    F64(Vec<f64>),
    /// Integers (int64 and narrower).
    I64(Vec<i64>),
}

impl Values {
    fn empty_like(&self) -> Self {
        match self {
            Values::F32(_) => Values::F32(Vec::new()),
            Values::F64(_) => Values::F64(Vec::new()),
            Values::I64(_) => Values::I64(Vec::new()),
        }
    }

    fn append(&mut self, other: Values) -> Result<(), String> {
        match (self, other) {
            (Values::F32(a), Values::F32(b)) => a.extend(b),
            (Values::F64(a), Values::F64(b)) => a.extend(b),
            (Values::I64(a), Values::I64(b)) => a.extend(b),
            _ => return Err("the element type changes between row groups".into()),
        }
        Ok(())
    }

    /// Values `a..b`.
    pub fn slice(&self, a: usize, b: usize) -> Values {
        match self {
            Values::F32(v) => Values::F32(v[a..b].to_vec()),
            Values::F64(v) => Values::F64(v[a..b].to_vec()),
            Values::I64(v) => Values::I64(v[a..b].to_vec()),
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::I64(v) => v.len(),
        }
    }

    /// Whether there is no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values as f32 (float64 and integers converted).
    pub fn to_f32(&self) -> Vec<f32> {
        match self {
            Values::F32(v) => v.clone(),
            Values::F64(v) => v.iter().map(|&x| x as f32).collect(),
            Values::I64(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }

    /// The values as f64.
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            Values::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            Values::F64(v) => v.clone(),
            Values::I64(v) => v.iter().map(|&x| x as f64).collect(),
        }
    }
}

/// One column: its values and where each row's values start (`offsets.len() == rows + 1`).
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    /// The flattened values.
    pub values: Values,
    /// Row boundaries into `values`.
    pub offsets: Vec<usize>,
}

impl Column {
    /// Rows in the column.
    pub fn rows(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// The values per row when every row has the same number, else `None`.
    pub fn width(&self) -> Option<usize> {
        let w = self.offsets.get(1)? - self.offsets[0];
        self.offsets.windows(2).all(|p| p[1] - p[0] == w).then_some(w)
    }

    /// An integer column's values (one per row).
    pub fn ints(&self) -> Option<&[i64]> {
        match &self.values {
            Values::I64(v) if self.width() == Some(1) => Some(v),
            _ => None,
        }
    }
}

/// A whole parquet file's columns (numeric ones flattened; string columns apart).
#[derive(Clone, Debug, Default)]
pub struct Table {
    /// Rows in the file.
    pub rows: usize,
    /// Numeric columns by name.
    pub columns: HashMap<String, Column>,
    /// String columns (and lists of strings) by name: each row's strings.
    pub strings: HashMap<String, Vec<Vec<String>>>,
    /// Column names in the file's order.
    pub names: Vec<String>,
}

impl Table {
    /// Reads every row group of `path`.
    pub fn read(path: &Path) -> Result<Self, LeRobotError> {
        let file = File::open(path).map_err(LeRobotError::io(path, "opening"))?;
        let parquet = |source| LeRobotError::Parquet { path: path.to_path_buf(), source };
        let reader = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet)?.build().map_err(parquet)?;
        let mut table = Table::default();
        for batch in reader {
            let batch = batch.map_err(|source| LeRobotError::Arrow { path: path.to_path_buf(), source })?;
            table.append(path, &batch)?;
        }
        Ok(table)
    }

    fn append(&mut self, path: &Path, batch: &RecordBatch) -> Result<(), LeRobotError> {
        let schema = batch.schema();
        if self.names.is_empty() {
            self.names = schema.fields().iter().map(|f| f.name().clone()).collect();
        }
        for (field, array) in schema.fields().iter().zip(batch.columns()) {
            let name = field.name();
            let bad = |detail: String| LeRobotError::invalid(path, format!("column {name}"), detail);
            if let Some(rows) = string_rows(array.as_ref()) {
                let rows = rows.map_err(bad)?;
                self.strings.entry(name.clone()).or_default().extend(rows);
                continue;
            }
            let (values, offsets) = flatten(array.as_ref()).map_err(bad)?;
            let col = self
                .columns
                .entry(name.clone())
                .or_insert_with(|| Column { values: values.empty_like(), offsets: vec![0] });
            let base = col.values.len();
            col.values.append(values).map_err(bad)?;
            let first = offsets[0];
            col.offsets.extend(offsets[1..].iter().map(|o| base + o - first));
        }
        self.rows += batch.num_rows();
        Ok(())
    }

    /// The numeric column `name`, or an error naming the file and the column.
    pub fn column(&self, path: &Path, name: &str) -> Result<&Column, LeRobotError> {
        self.columns.get(name).ok_or_else(|| LeRobotError::invalid(path, format!("column {name}"), "missing"))
    }

    /// The integer column `name` (one value per row).
    pub fn ints(&self, path: &Path, name: &str) -> Result<&[i64], LeRobotError> {
        self.column(path, name)?
            .ints()
            .ok_or_else(|| LeRobotError::invalid(path, format!("column {name}"), "expected one integer per row"))
    }
}

/// Strings per row, when `a` is a string column or a list of strings.
fn string_rows(a: &dyn Array) -> Option<Result<Vec<Vec<String>>, String>> {
    let one = |a: &dyn Array| -> Option<Vec<String>> {
        match a.data_type() {
            DataType::Utf8 => Some(a.as_string::<i32>().iter().map(|s| s.unwrap_or_default().to_string()).collect()),
            DataType::LargeUtf8 => {
                Some(a.as_string::<i64>().iter().map(|s| s.unwrap_or_default().to_string()).collect())
            }
            DataType::Utf8View => Some(a.as_string_view().iter().map(|s| s.unwrap_or_default().to_string()).collect()),
            _ => None,
        }
    };
    if let Some(v) = one(a) {
        if a.null_count() > 0 {
            return Some(Err(format!("{} null strings", a.null_count())));
        }
        return Some(Ok(v.into_iter().map(|s| vec![s]).collect()));
    }
    if let DataType::List(inner) = a.data_type()
        && matches!(inner.data_type(), DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View)
    {
        let l = a.as_list::<i32>();
        if l.values().null_count() > 0 {
            return Some(Err(format!("{} null strings", l.values().null_count())));
        }
        let all = one(l.values().as_ref())?;
        let rows = l.value_offsets().windows(2).map(|w| all[w[0] as usize..w[1] as usize].to_vec()).collect();
        return Some(Ok(rows));
    }
    None
}

/// Flattens lists of lists of ... of numbers: the leaf values and each row's start in them.
fn flatten(a: &dyn Array) -> Result<(Values, Vec<usize>), String> {
    if a.null_count() > 0 {
        return Err(format!("{} null values (every frame must have a value)", a.null_count()));
    }
    let leaf = |v: Values| {
        let n = v.len();
        Ok((v, (0..=n).collect()))
    };
    match a.data_type() {
        DataType::List(_) => {
            let l = a.as_list::<i32>();
            let (v, child) = flatten(l.values().as_ref())?;
            Ok((v, l.value_offsets().iter().map(|&o| child[o as usize]).collect()))
        }
        DataType::LargeList(_) => {
            let l = a.as_list::<i64>();
            let (v, child) = flatten(l.values().as_ref())?;
            Ok((v, l.value_offsets().iter().map(|&o| child[o as usize]).collect()))
        }
        DataType::FixedSizeList(_, n) => {
            let l = a.as_fixed_size_list();
            let (v, child) = flatten(l.values().as_ref())?;
            // `value_offset` counts in `values()`, whichever way this Arrow version slices.
            let end = if l.is_empty() { 0 } else { l.value_offset_at(l.len() - 1) + *n as usize };
            let mut offs: Vec<usize> = (0..l.len()).map(|i| child[l.value_offset_at(i)]).collect();
            offs.push(child[end]);
            Ok((v, offs))
        }
        DataType::Float32 => leaf(Values::F32(a.as_primitive::<Float32Type>().values().to_vec())),
        DataType::Float64 => leaf(Values::F64(a.as_primitive::<Float64Type>().values().to_vec())),
        DataType::Int64 => leaf(Values::I64(a.as_primitive::<Int64Type>().values().to_vec())),
        DataType::Int32 => {
            leaf(Values::I64(a.as_primitive::<Int32Type>().values().iter().map(|&x| i64::from(x)).collect()))
        }
        DataType::Boolean => leaf(Values::I64(a.as_boolean().iter().map(|b| i64::from(b.unwrap_or(false))).collect())),
        other => Err(format!("unsupported type {other}")),
    }
}

/// The list item field LeRobot's files carry (`element`, nullable).
fn item(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("element", dt, true))
}

/// Nests `leaf` (all rows' values) into `shape` per row: a plain column for `[1]`, a fixed-size
/// list for one axis, nested lists below that (the `datasets` ArrayND storage).
pub fn nested(leaf: ArrayRef, shape: &[usize]) -> ArrayRef {
    if shape == [1] {
        return leaf;
    }
    if let [n] = shape {
        let dt = leaf.data_type().clone();
        return Arc::new(FixedSizeListArray::new(item(dt), *n as i32, leaf, None));
    }
    list_all(leaf, shape)
}

/// A column of `shape`-sized f32 values, and its field (with the `datasets` extension name and
/// metadata on grids of 2 to 5 axes, as LeRobot's writer leaves them).
pub fn f32_column(name: &str, values: Vec<f32>, shape: &[usize]) -> (Field, ArrayRef) {
    let arr = nested(Arc::new(Float32Array::from(values)), shape);
    let mut field = Field::new(name, arr.data_type().clone(), true);
    if (2..=5).contains(&shape.len()) {
        let dims = shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ");
        field = field.with_metadata(
            [
                (
                    "ARROW:extension:name".to_string(),
                    format!("datasets.features.features.Array{}DExtensionType", shape.len()),
                ),
                ("ARROW:extension:metadata".to_string(), format!("[[{dims}], \"float32\"]")),
            ]
            .into_iter()
            .collect::<HashMap<String, String>>(),
        );
    }
    (field, arr)
}

/// A column of f64 values of `shape` per row.
pub fn f64_column(name: &str, values: Vec<f64>, shape: &[usize]) -> (Field, ArrayRef) {
    let arr = list_all(Arc::new(Float64Array::from(values)), shape);
    (Field::new(name, arr.data_type().clone(), true), arr)
}

/// A column of i64 values of `shape` per row (`[1]` for a plain column).
pub fn i64_column(name: &str, values: Vec<i64>, shape: &[usize]) -> (Field, ArrayRef) {
    let arr = nested(Arc::new(Int64Array::from(values)), shape);
    (Field::new(name, arr.data_type().clone(), true), arr)
}

/// A column of i64 lists of `shape` per row, variable lists at every axis (the statistics'
/// columns of `meta/episodes`).
pub fn i64_list_column(name: &str, values: Vec<i64>, shape: &[usize]) -> (Field, ArrayRef) {
    let arr = list_all(Arc::new(Int64Array::from(values)), shape);
    (Field::new(name, arr.data_type().clone(), true), arr)
}

/// Nests `leaf` into variable lists at every axis of `shape` (even a single one).
fn list_all(leaf: ArrayRef, shape: &[usize]) -> ArrayRef {
    let mut arr = leaf;
    for &n in shape.iter().rev() {
        let rows = arr.len() / n;
        let dt = arr.data_type().clone();
        arr = Arc::new(ListArray::new(item(dt), OffsetBuffer::from_lengths(std::iter::repeat_n(n, rows)), arr, None));
    }
    arr
}

/// A parquet file written one row group at a time (one per episode, as LeRobot's files are),
/// under `<path>.partial` until [`ParquetStream::finish`] renames it.
pub struct ParquetStream {
    path: PathBuf,
    partial: PathBuf,
    schema: SchemaRef,
    writer: ArrowWriter<BufWriter<File>>,
}

impl ParquetStream {
    /// Starts `path` with the columns' schema and its key-value `metadata` (snappy, as pandas
    /// and `datasets` write), and writes `columns` as its first row group.
    pub fn create(
        path: &Path,
        columns: Vec<(Field, ArrayRef)>,
        metadata: HashMap<String, String>,
    ) -> Result<Self, LeRobotError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(LeRobotError::io(dir, "creating"))?;
        }
        let partial = crate::partial_path(path);
        let fields: Vec<Field> = columns.iter().map(|(f, _)| f.clone()).collect();
        let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
        let file = File::create(&partial).map_err(LeRobotError::io(&partial, "creating"))?;
        let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
        let writer = ArrowWriter::try_new(BufWriter::new(file), schema.clone(), Some(props))
            .map_err(|source| LeRobotError::Parquet { path: path.to_path_buf(), source })?;
        let mut s = Self { path: path.to_path_buf(), partial, schema, writer };
        s.write(columns)?;
        Ok(s)
    }

    /// Appends `columns` (the file's schema, in order) as one row group.
    pub fn write(&mut self, columns: Vec<(Field, ArrayRef)>) -> Result<(), LeRobotError> {
        let arrays = columns.into_iter().map(|(_, a)| a).collect();
        let batch = RecordBatch::try_new(self.schema.clone(), arrays)
            .map_err(|source| LeRobotError::Arrow { path: self.path.clone(), source })?;
        let parquet = |source| LeRobotError::Parquet { path: self.path.clone(), source };
        self.writer.write(&batch).map_err(parquet)?;
        self.writer.flush().map_err(parquet)
    }

    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.writer.bytes_written() as u64
    }

    /// Writes the footer and moves the file into place; returns its size.
    pub fn finish(self) -> Result<u64, LeRobotError> {
        let Self { path, partial, writer, .. } = self;
        let inner = writer.into_inner().map_err(|source| LeRobotError::Parquet { path: path.clone(), source })?;
        let file = inner.into_inner().map_err(|e| LeRobotError::Io {
            path: partial.clone(),
            op: "writing",
            source: e.into_error(),
        })?;
        file.sync_all().map_err(LeRobotError::io(&partial, "syncing"))?;
        let len = file.metadata().map(|m| m.len()).unwrap_or(0);
        std::fs::rename(&partial, &path).map_err(LeRobotError::io(&path, "moving into place"))?;
        Ok(len)
    }
}

/// Writes `columns` as one parquet file of one row group (see [`ParquetStream`]).
pub fn write_parquet(
    path: &Path,
    columns: Vec<(Field, ArrayRef)>,
    metadata: HashMap<String, String>,
) -> Result<u64, LeRobotError> {
    ParquetStream::create(path, columns, metadata)?.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_columns_flatten_back() {
        let vals: Vec<f32> = (0..2 * 24).map(|i| i as f32).collect();
        let (_, arr) = f32_column("g", vals.clone(), &[2, 3, 4]);
        assert_eq!(arr.len(), 2);
        let (v, offs) = flatten(arr.as_ref()).unwrap();
        assert_eq!(v, Values::F32(vals.clone()));
        assert_eq!(offs, vec![0, 24, 48]);
        let (_, arr) = f32_column("v", vals[..14].to_vec(), &[7]);
        assert!(matches!(arr.data_type(), DataType::FixedSizeList(_, 7)));
        let (v, offs) = flatten(arr.slice(1, 1).as_ref()).unwrap();
        let Values::F32(v) = v else { panic!("f32") };
        assert_eq!(v[offs[0]..offs[1]], vals[7..14]);
    }
}
