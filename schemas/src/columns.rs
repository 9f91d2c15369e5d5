//! Row structs to Arrow batches and back, for the small per-frame tables that later stages
//! write (predictions, curation scores): one typed column per field, errors that name the
//! file and the column.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, Field, Float32Type, Int64Type, Schema};

use crate::error::{Error, Result};

/// Builds a batch from `rows`, one column per call.
pub(crate) struct BatchBuilder<'a, T> {
    rows: &'a [T],
    fields: Vec<Field>,
    columns: Vec<ArrayRef>,
}

fn pair_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, true))
}

impl<'a, T> BatchBuilder<'a, T> {
    /// An empty builder over `rows`.
    pub fn new(rows: &'a [T]) -> Self {
        BatchBuilder {
            rows,
            fields: Vec::new(),
            columns: Vec::new(),
        }
    }

    fn push(mut self, name: &str, column: ArrayRef) -> Self {
        self.fields
            .push(Field::new(name, column.data_type().clone(), false));
        self.columns.push(column);
        self
    }

    /// An `int64` column.
    pub fn i64(self, name: &str, f: impl Fn(&T) -> i64) -> Self {
        let c = Int64Array::from_iter_values(self.rows.iter().map(f));
        self.push(name, Arc::new(c))
    }

    /// A `float32` column.
    pub fn f32(self, name: &str, f: impl Fn(&T) -> f32) -> Self {
        let c = Float32Array::from_iter_values(self.rows.iter().map(f));
        self.push(name, Arc::new(c))
    }

    /// A `bool` column.
    pub fn bool(self, name: &str, f: impl Fn(&T) -> bool) -> Self {
        let c: BooleanArray = self.rows.iter().map(|r| Some(f(r))).collect();
        self.push(name, Arc::new(c))
    }

    /// A `utf8` column.
    pub fn utf8(self, name: &str, f: impl Fn(&T) -> &str) -> Self {
        let c = StringArray::from_iter_values(self.rows.iter().map(f));
        self.push(name, Arc::new(c))
    }

    /// A `fixed_size_list<float32>[2]` column.
    pub fn pair(self, name: &str, f: impl Fn(&T) -> [f32; 2]) -> Result<Self> {
        let values = Float32Array::from_iter_values(self.rows.iter().flat_map(f));
        let c = FixedSizeListArray::try_new(pair_field(), 2, Arc::new(values), None)?;
        Ok(self.push(name, Arc::new(c)))
    }

    /// The batch.
    pub fn finish(self) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Arc::new(Schema::new(self.fields)),
            self.columns,
        )?)
    }
}

/// Typed access to the columns of a batch read from `path`.
pub(crate) struct Columns<'a> {
    batch: &'a RecordBatch,
    path: &'a Path,
    hint: &'static str,
}

impl<'a> Columns<'a> {
    /// The columns of `batch`, read from `path`.
    pub fn new(batch: &'a RecordBatch, path: &'a Path) -> Self {
        Columns {
            batch,
            path,
            hint: "",
        }
    }

    /// The same, with `hint` added to every missing-column error: what most likely wrote
    /// such a file.
    pub fn with_hint(self, hint: &'static str) -> Self {
        Columns { hint, ..self }
    }

    fn bad(&self, name: &str) -> Error {
        let hint = if self.hint.is_empty() {
            String::new()
        } else {
            format!(" ({})", self.hint)
        };
        Error::layout(
            self.path,
            format!("column {name} missing or of another type{hint}"),
        )
    }

    fn get(&self, name: &str) -> Result<&'a ArrayRef> {
        self.batch
            .column_by_name(name)
            .ok_or_else(|| self.bad(name))
    }

    /// An `int64` column.
    pub fn i64(&self, name: &str) -> Result<&'a Int64Array> {
        self.get(name)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| self.bad(name))
    }

    /// A `float32` column.
    pub fn f32(&self, name: &str) -> Result<&'a Float32Array> {
        self.get(name)?
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| self.bad(name))
    }

    /// A `bool` column.
    pub fn bool(&self, name: &str) -> Result<&'a BooleanArray> {
        self.get(name)?
            .as_boolean_opt()
            .ok_or_else(|| self.bad(name))
    }

    /// A `utf8` column.
    pub fn utf8(&self, name: &str) -> Result<&'a StringArray> {
        self.get(name)?
            .as_string_opt::<i32>()
            .ok_or_else(|| self.bad(name))
    }

    /// The flat values of a `fixed_size_list<float32>[2]` column (`2 × rows` of them).
    pub fn pair(&self, name: &str) -> Result<Float32Array> {
        self.get(name)?
            .as_fixed_size_list_opt()
            .and_then(|l| l.values().as_primitive_opt::<Float32Type>().cloned())
            .filter(|v| v.len() == 2 * self.batch.num_rows())
            .ok_or_else(|| self.bad(name))
    }
}
