//! Arrow schemas and conversions of the Parquet tables: frames, episodes, tasks and sources.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, BinaryArray, FixedSizeListArray, FixedSizeListBuilder, Float32Array,
    Float64Array, Float64Builder, Int64Array, ListArray, ListBuilder, RecordBatch, StringArray,
    StructArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Fields, Float64Type, Int64Type, Schema, SchemaRef};
use serde_json::{Value, json};

use crate::episode::EncodedFrame;
use crate::error::{Error, Result};
use crate::layout::{col, ep};
use crate::meta::{self, EpisodeMeta, Feature, RawAction, Source, SplitReason};
use crate::stats::FeatureStats;

fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn action_item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, true))
}

/// The HF `datasets` feature description of a column (the `huggingface` schema metadata).
fn hf_feature(feature: &Feature) -> Value {
    match (feature.dtype.as_str(), feature.shape.as_slice()) {
        ("image", _) => json!({"_type": "Image"}),
        (dtype, [1]) => json!({"dtype": dtype, "_type": "Value"}),
        (dtype, [n]) => {
            json!({"feature": {"dtype": dtype, "_type": "Value"}, "length": n, "_type": "Sequence"})
        }
        (dtype, _) => json!({"dtype": dtype, "_type": "Value"}),
    }
}

/// The Arrow schema of a data file, with the `huggingface` metadata HF `datasets` reads
/// (`ARROW:schema` is added by the Parquet writer, so `action` reads back as a fixed-size list).
pub fn frame_schema(image_size: (u32, u32), weighted: bool) -> SchemaRef {
    let features = meta::features(image_size, weighted);
    let order = [
        col::IMAGE,
        col::ACTION,
        col::TIMESTAMP,
        col::FRAME_INDEX,
        col::EPISODE_INDEX,
        col::INDEX,
        col::TASK_INDEX,
        col::LOG_TIME_NS,
        col::WEIGHT,
    ];
    let hf: serde_json::Map<String, Value> = order
        .iter()
        .filter_map(|n| Some((n.to_string(), hf_feature(features.get(*n)?))))
        .collect();
    let fields = vec![
        Field::new(col::IMAGE, DataType::Struct(image_fields()), true),
        Field::new(col::ACTION, DataType::FixedSizeList(action_item(), 2), true),
        Field::new(col::TIMESTAMP, DataType::Float32, true),
        Field::new(col::FRAME_INDEX, DataType::Int64, true),
        Field::new(col::EPISODE_INDEX, DataType::Int64, true),
        Field::new(col::INDEX, DataType::Int64, true),
        Field::new(col::TASK_INDEX, DataType::Int64, true),
        Field::new(col::LOG_TIME_NS, DataType::Int64, true),
    ];
    let mut fields = fields;
    if weighted {
        fields.push(Field::new(col::WEIGHT, DataType::Float32, true));
    }
    let metadata = HashMap::from([(
        "huggingface".to_string(),
        json!({"info": {"features": hf}}).to_string(),
    )]);
    Arc::new(Schema::new_with_metadata(fields, metadata))
}

/// Where a batch of frames sits in the dataset.
#[derive(Debug, Clone, Copy)]
pub struct Placement {
    /// Its episode.
    pub episode_index: i64,
    /// Global `index` of its first frame.
    pub first_index: i64,
    /// `frame_index` of its first frame (a batch may be a later piece of its episode).
    pub first_frame: i64,
    /// The dataset's frame rate (`timestamp = frame_index / fps`).
    pub fps: u32,
}

/// Frames of one episode as a data-file batch.
pub fn frames_batch(
    schema: &SchemaRef,
    frames: &[EncodedFrame],
    at: Placement,
) -> Result<RecordBatch> {
    let images = BinaryArray::from_iter_values(frames.iter().map(|f| f.png.as_slice()));
    let actions = Float32Array::from_iter_values(frames.iter().flat_map(|f| f.action));
    let times = Int64Array::from_iter_values(frames.iter().map(|f| f.log_time_ns));
    let weights = Float32Array::from_iter_values(frames.iter().map(|f| f.weight.unwrap_or(1.0)));
    assemble(
        schema,
        Arc::new(images),
        Arc::new(actions),
        Arc::new(times),
        Arc::new(weights),
        at,
    )
}

/// Re-places a data-file batch (the episode and index columns are rewritten).
pub fn reindex_batch(
    schema: &SchemaRef,
    batch: &RecordBatch,
    at: Placement,
) -> Result<RecordBatch> {
    let image = column(batch, col::IMAGE)?
        .as_struct_opt()
        .ok_or_else(|| bad_column(col::IMAGE))?;
    let action = column(batch, col::ACTION)?
        .as_fixed_size_list_opt()
        .ok_or_else(|| bad_column(col::ACTION))?;
    let times = column(batch, col::LOG_TIME_NS)?.clone();
    let weights = match batch.column_by_name(col::WEIGHT) {
        Some(w) => w.clone(),
        None => Arc::new(Float32Array::from_value(1.0, batch.num_rows())),
    };
    assemble(
        schema,
        image.column(0).clone(),
        action.values().clone(),
        times,
        weights,
        at,
    )
}

fn assemble(
    schema: &SchemaRef,
    png: ArrayRef,
    action_values: ArrayRef,
    log_times: ArrayRef,
    weights: ArrayRef,
    at: Placement,
) -> Result<RecordBatch> {
    let n = png.len();
    let paths: ArrayRef = Arc::new(StringArray::new_null(n));
    let image = StructArray::try_new(image_fields(), vec![png, paths], None)?;
    let action = FixedSizeListArray::try_new(action_item(), 2, action_values, None)?;
    let frame = |k: usize| at.first_frame + k as i64;
    let timestamp = Float32Array::from_iter_values(
        (0..n).map(|k| (frame(k) as f64 / at.fps.max(1) as f64) as f32),
    );
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(image),
        Arc::new(action),
        Arc::new(timestamp),
        Arc::new(Int64Array::from_iter_values((0..n).map(frame))),
        Arc::new(Int64Array::from_value(at.episode_index, n)),
        Arc::new(Int64Array::from_iter_values(
            (0..n).map(|k| at.first_index + k as i64),
        )),
        Arc::new(Int64Array::from_value(0, n)),
        log_times,
    ];
    // Only a weighted schema has the column; the others leave the weights out.
    if schema.column_with_name(col::WEIGHT).is_some() {
        columns.push(weights);
    }
    Ok(RecordBatch::try_new(schema.clone(), columns)?)
}

fn bad_column(name: &str) -> Error {
    Error::layout(name, "column has an unexpected type")
}

fn column<'a>(batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::layout(name, "column missing"))
}

/// A frame read back from a data file.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRow {
    /// PNG bytes.
    pub png: Vec<u8>,
    /// `[forward, turn]`.
    pub action: [f32; 2],
    /// `frame_index / fps`.
    pub timestamp: f32,
    /// Position in the episode.
    pub frame_index: i64,
    /// The episode.
    pub episode_index: i64,
    /// Global row.
    pub index: i64,
    /// Source log time.
    pub log_time_ns: i64,
    /// The `weight` column of an exported dataset.
    pub weight: Option<f32>,
}

/// Reads the rows of a data-file batch; without `with_png` the image bytes are left empty.
pub fn frame_rows(batch: &RecordBatch, with_png: bool) -> Result<Vec<FrameRow>> {
    let image = column(batch, col::IMAGE)?
        .as_struct_opt()
        .ok_or_else(|| bad_column(col::IMAGE))?;
    if image.null_count() > 0 {
        return Err(Error::layout(col::IMAGE, "column holds nulls"));
    }
    let png = image
        .column_by_name("bytes")
        .and_then(|c| c.as_binary_opt::<i32>())
        .ok_or_else(|| bad_column(col::IMAGE))?;
    if png.null_count() > 0 {
        return Err(Error::layout(
            col::IMAGE,
            "frames without their bytes (stored by path?): qbc reads images held in the file",
        ));
    }
    let action = column(batch, col::ACTION)?
        .as_fixed_size_list_opt()
        .ok_or_else(|| bad_column(col::ACTION))?;
    let values = action
        .values()
        .as_primitive_opt::<arrow::datatypes::Float32Type>()
        .ok_or_else(|| bad_column(col::ACTION))?;
    if action.value_length() != 2 || values.len() != 2 * batch.num_rows() {
        return Err(bad_column(col::ACTION));
    }
    let ts = column(batch, col::TIMESTAMP)?
        .as_primitive_opt::<arrow::datatypes::Float32Type>()
        .ok_or_else(|| bad_column(col::TIMESTAMP))?;
    let i64col = |name: &str| -> Result<&Int64Array> {
        column(batch, name)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad_column(name))
    };
    let weight = match batch.column_by_name(col::WEIGHT) {
        Some(c) => Some(
            c.as_primitive_opt::<arrow::datatypes::Float32Type>()
                .ok_or_else(|| bad_column(col::WEIGHT))?,
        ),
        None => None,
    };
    let (fi, ei, ix, lt) = (
        i64col(col::FRAME_INDEX)?,
        i64col(col::EPISODE_INDEX)?,
        i64col(col::INDEX)?,
        i64col(col::LOG_TIME_NS)?,
    );
    // A null reads as 0 (or as no image) through `value`: refused, as a wrong value.
    let nullable: [(&str, &dyn Array); 7] = [
        (col::ACTION, action),
        (col::ACTION, values),
        (col::TIMESTAMP, ts),
        (col::FRAME_INDEX, fi),
        (col::EPISODE_INDEX, ei),
        (col::INDEX, ix),
        (col::LOG_TIME_NS, lt),
    ];
    if let Some((name, _)) = nullable.iter().find(|(_, a)| a.null_count() > 0) {
        return Err(Error::layout(*name, "column holds nulls"));
    }
    if weight.is_some_and(|w| w.null_count() > 0) {
        return Err(Error::layout(col::WEIGHT, "column holds nulls"));
    }
    // A NaN or infinite action trains a NaN policy, and a NaN timestamp puts a frame nowhere
    // on a timeline: refused here, where every reader of frames passes.
    let finite = |name: &str, r: usize, v: f32| match v.is_finite() {
        true => Ok(v),
        false => Err(Error::layout(
            name,
            format!("row {r} holds {v}, not a finite number"),
        )),
    };
    (0..batch.num_rows())
        .map(|r| {
            Ok(FrameRow {
                png: if with_png {
                    png.value(r).to_vec()
                } else {
                    Vec::new()
                },
                action: [
                    finite(col::ACTION, r, values.value(2 * r))?,
                    finite(col::ACTION, r, values.value(2 * r + 1))?,
                ],
                timestamp: finite(col::TIMESTAMP, r, ts.value(r))?,
                frame_index: fi.value(r),
                episode_index: ei.value(r),
                index: ix.value(r),
                log_time_ns: lt.value(r),
                weight: weight
                    .map(|w| finite(col::WEIGHT, r, w.value(r)))
                    .transpose()?,
            })
        })
        .collect()
}

fn list_f64(rows: impl Iterator<Item = Vec<f64>>) -> ListArray {
    let rows: Vec<Vec<f64>> = rows.collect();
    let offsets = OffsetBuffer::from_lengths(rows.iter().map(Vec::len));
    let values = Float64Array::from_iter_values(rows.into_iter().flatten());
    ListArray::new(
        Arc::new(Field::new("item", DataType::Float64, true)),
        offsets,
        Arc::new(values),
        None,
    )
}

fn list_i64(rows: impl Iterator<Item = Vec<i64>>) -> ListArray {
    let rows: Vec<Vec<i64>> = rows.collect();
    let offsets = OffsetBuffer::from_lengths(rows.iter().map(Vec::len));
    let values = Int64Array::from_iter_values(rows.into_iter().flatten());
    ListArray::new(
        Arc::new(Field::new("item", DataType::Int64, true)),
        offsets,
        Arc::new(values),
        None,
    )
}

/// The episode table (`meta/episodes/…`) as one batch, with `stats/<feature>/<stat>` columns.
pub fn episodes_batch(
    episodes: &[EpisodeMeta],
    features: &BTreeMap<String, Feature>,
) -> Result<RecordBatch> {
    let mut fields = Vec::new();
    let mut columns: Vec<ArrayRef> = Vec::new();
    let mut push = |name: &str, array: ArrayRef| {
        fields.push(Field::new(name, array.data_type().clone(), true));
        columns.push(array);
    };
    let ints = |f: &dyn Fn(&EpisodeMeta) -> u64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            episodes.iter().map(|e| f(e) as i64),
        ))
    };
    push(ep::EPISODE_INDEX, ints(&|e| e.episode_index));
    let tasks: Vec<Option<Vec<Option<String>>>> = episodes
        .iter()
        .map(|e| Some(e.tasks.iter().cloned().map(Some).collect()))
        .collect();
    let task_values = StringArray::from_iter(tasks.iter().flatten().flatten().cloned());
    let task_offsets = OffsetBuffer::from_lengths(episodes.iter().map(|e| e.tasks.len()));
    push(
        ep::TASKS,
        Arc::new(ListArray::new(
            Arc::new(Field::new("item", DataType::Utf8, true)),
            task_offsets,
            Arc::new(task_values),
            None,
        )),
    );
    push(ep::LENGTH, ints(&|e| e.length));
    push(ep::FROM, ints(&|e| e.dataset_from_index));
    push(ep::TO, ints(&|e| e.dataset_to_index));
    push(ep::DATA_CHUNK, ints(&|e| e.data_chunk_index));
    push(ep::DATA_FILE, ints(&|e| e.data_file_index));
    push(ep::META_CHUNK, ints(&|_| 0));
    push(ep::META_FILE, ints(&|_| 0));
    for feature in features.keys() {
        let of = |e: &EpisodeMeta| e.stats.get(feature).cloned();
        for stat in meta::stat_names() {
            let name = meta::stats_column(feature, stat);
            if stat == "count" {
                push(
                    &name,
                    Arc::new(list_i64(
                        episodes
                            .iter()
                            .map(|e| vec![of(e).map_or(0, |s| s.count as i64)]),
                    )),
                );
            } else {
                let values = |e: &EpisodeMeta| {
                    of(e)
                        .and_then(|s| s.get(stat).map(<[f64]>::to_vec))
                        .unwrap_or_default()
                };
                push(&name, Arc::new(list_f64(episodes.iter().map(values))));
            }
        }
    }
    Ok(RecordBatch::try_new(
        Arc::new(Schema::new(fields)),
        columns,
    )?)
}

/// Reads the episode table back.
pub fn episodes_from_batch(batch: &RecordBatch) -> Result<Vec<EpisodeMeta>> {
    let int = |name: &str| -> Result<&Int64Array> {
        column(batch, name)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad_column(name))
    };
    let tasks = column(batch, ep::TASKS)?
        .as_list_opt::<i32>()
        .ok_or_else(|| bad_column(ep::TASKS))?;
    let (idx, len, from, to, chunk, file) = (
        int(ep::EPISODE_INDEX)?,
        int(ep::LENGTH)?,
        int(ep::FROM)?,
        int(ep::TO)?,
        int(ep::DATA_CHUNK)?,
        int(ep::DATA_FILE)?,
    );
    // Features with statistics, recovered from the column names.
    let mut stat_features: Vec<String> = batch
        .schema()
        .fields()
        .iter()
        .filter_map(|f| {
            f.name()
                .strip_prefix(ep::STATS_PREFIX)?
                .strip_suffix("/count")
                .map(str::to_string)
        })
        .collect();
    stat_features.sort();
    // Negative or null, a position would read as 0: refused.
    let u = |name: &str, a: &Int64Array, r: usize| -> Result<u64> {
        match a.is_valid(r) {
            false => Err(Error::layout(name, format!("row {r} is null"))),
            true => u64::try_from(a.value(r)).map_err(|_| {
                Error::layout(name, format!("row {r}: {} is not 0 or more", a.value(r)))
            }),
        }
    };
    let mut out = Vec::with_capacity(batch.num_rows());
    for r in 0..batch.num_rows() {
        let task_list = tasks.value(r);
        let task_strings = task_list
            .as_string_opt::<i32>()
            .ok_or_else(|| bad_column(ep::TASKS))?;
        let mut stats = BTreeMap::new();
        for feature in &stat_features {
            let get = |stat: &str| -> Option<Vec<f64>> {
                let c = batch
                    .column_by_name(&meta::stats_column(feature, stat))?
                    .as_list_opt::<i32>()?;
                Some(
                    c.value(r)
                        .as_primitive_opt::<Float64Type>()?
                        .values()
                        .to_vec(),
                )
            };
            let count_column = meta::stats_column(feature, "count");
            // A count in another writer's shape leaves the statistics out; a list of counts
            // that is not one value of 0 or more is an error.
            let counts = (batch.column_by_name(&count_column))
                .and_then(|c| c.as_list_opt::<i32>())
                .filter(|c| c.value_type() == DataType::Int64);
            let count = match counts {
                None => 0,
                Some(c) => c
                    .is_valid(r)
                    .then(|| c.value(r))
                    .and_then(|v| {
                        let v = v.as_primitive_opt::<Int64Type>()?;
                        (v.len() == 1 && v.is_valid(0)).then(|| u64::try_from(v.value(0)).ok())?
                    })
                    .ok_or_else(|| {
                        Error::layout(
                            &count_column,
                            format!("row {r}: not one count of 0 or more"),
                        )
                    })?,
            };
            // Statistics of an older writer may lack some (the quantiles) or hold them in
            // another shape (nested lists), and a feature without statistics is written with a
            // count of 0: all left out. Flat lists of unequal lengths or not finite numbers
            // would break the pooled statistics.
            let flat = |stat: &str| {
                let c = batch.column_by_name(&meta::stats_column(feature, stat));
                c.is_some_and(|c| {
                    matches!(c.data_type(), DataType::List(f) if f.data_type() == &DataType::Float64)
                })
            };
            let present = count > 0 && FeatureStats::names().all(flat);
            match FeatureStats::from_named(count, get) {
                Some(s) => {
                    stats.insert(feature.clone(), s);
                }
                None if present => {
                    return Err(Error::layout(
                        meta::stats_column(feature, "*"),
                        format!(
                            "row {r}: statistics of unequal lengths, empty or not finite numbers"
                        ),
                    ));
                }
                None => {}
            }
        }
        out.push(EpisodeMeta {
            episode_index: u(ep::EPISODE_INDEX, idx, r)?,
            tasks: task_strings.iter().flatten().map(str::to_string).collect(),
            length: u(ep::LENGTH, len, r)?,
            dataset_from_index: u(ep::FROM, from, r)?,
            dataset_to_index: u(ep::TO, to, r)?,
            data_chunk_index: u(ep::DATA_CHUNK, chunk, r)?,
            data_file_index: u(ep::DATA_FILE, file, r)?,
            stats,
        });
    }
    Ok(out)
}

/// `meta/tasks.parquet`: `task_index` plus `task` marked as the pandas index (without the
/// pandas metadata LeRobot silently reads every task as 0).
pub fn tasks_batch(tasks: &[String]) -> Result<RecordBatch> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "qbc", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema = Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("task", DataType::Utf8, true),
        ],
        HashMap::from([("pandas".to_string(), pandas.to_string())]),
    );
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
        Arc::new(StringArray::from_iter_values(tasks)),
    ];
    Ok(RecordBatch::try_new(Arc::new(schema), columns)?)
}

/// Reads `task` strings in `task_index` order.
pub fn tasks_from_batch(batch: &RecordBatch) -> Result<Vec<String>> {
    let tasks = column(batch, "task")?
        .as_string_opt::<i32>()
        .ok_or_else(|| bad_column("task"))?;
    Ok(tasks
        .iter()
        .map(|t| t.unwrap_or_default().to_string())
        .collect())
}

/// A column of `sources.parquet`: its name and how to read it off a [`Source`].
type SourceColumn<T> = (&'static str, fn(&Source) -> T);

/// The string columns of `sources.parquet`.
const SOURCE_STRINGS: [SourceColumn<String>; 8] = [
    ("file", |s| s.file.clone()),
    ("key", |s| s.key.clone()),
    ("image_topic", |s| s.image_topic.clone()),
    ("image_type", |s| s.image_type.clone()),
    ("action_topic", |s| s.action_topic.clone()),
    ("action_type", |s| s.action_type.clone()),
    ("split_reason", |s| s.split_reason.as_str().to_string()),
    ("options_json", |s| s.options_json.clone()),
];

/// The time columns of `sources.parquet`.
const SOURCE_TIMES: [SourceColumn<i64>; 2] = [
    ("start_log_time_ns", |s| s.start_log_time_ns),
    ("end_log_time_ns", |s| s.end_log_time_ns),
];

/// `meta/qbc/sources.parquet`: one row per episode, in episode order.
pub fn sources_batch(sources: &[Source]) -> Result<RecordBatch> {
    let mut fields = vec![Field::new("episode_index", DataType::Int64, false)];
    let mut columns: Vec<ArrayRef> = vec![Arc::new(Int64Array::from_iter_values(
        0..sources.len() as i64,
    ))];
    for (name, get) in SOURCE_STRINGS {
        fields.push(Field::new(name, DataType::Utf8, false));
        columns.push(Arc::new(StringArray::from_iter_values(
            sources.iter().map(get),
        )));
    }
    for (name, get) in SOURCE_TIMES {
        fields.push(Field::new(name, DataType::Int64, false));
        columns.push(Arc::new(Int64Array::from_iter_values(
            sources.iter().map(get),
        )));
    }
    let pair = || FixedSizeListBuilder::new(Float64Builder::new(), 2).with_field(f64_item());
    let mut scale = pair();
    let mut values = ListBuilder::new(pair()).with_field(pair_list_item());
    for raw in sources.iter().map(|s| s.raw_action.as_ref()) {
        for v in raw.map_or(&[][..], |r| &r.values) {
            values.values().values().append_slice(v);
            values.values().append(true);
        }
        values.append(raw.is_some());
        scale
            .values()
            .append_slice(&raw.map_or([0.0; 2], |r| r.scale));
        scale.append(raw.is_some());
    }
    for (name, column) in [
        (RAW_SCALE, Arc::new(scale.finish()) as ArrayRef),
        (RAW_VALUES, Arc::new(values.finish())),
    ] {
        fields.push(Field::new(name, column.data_type().clone(), true));
        columns.push(column);
    }
    Ok(RecordBatch::try_new(
        Arc::new(Schema::new(fields)),
        columns,
    )?)
}

/// `sources.parquet`'s [`RawAction::scale`] column, `fixed_size_list<float64>[2]`.
const RAW_SCALE: &str = "action_scale";
/// `sources.parquet`'s [`RawAction::values`] column, `list<fixed_size_list<float64>[2]>`.
const RAW_VALUES: &str = "raw_action";

fn f64_item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float64, true))
}

fn pair_list_item() -> Arc<Field> {
    Arc::new(Field::new(
        "item",
        DataType::FixedSizeList(f64_item(), 2),
        true,
    ))
}

/// The [`RawAction`] of each row, `None` where it is null or the columns are absent (datasets
/// written before qbc kept it).
fn raw_actions(batch: &RecordBatch) -> Result<Vec<Option<RawAction>>> {
    let (Some(scale), Some(values)) = (
        batch.column_by_name(RAW_SCALE),
        batch.column_by_name(RAW_VALUES),
    ) else {
        return Ok(vec![None; batch.num_rows()]);
    };
    // Every pair of a non-null row must be two numbers; a null row's slots are not read.
    let pairs = |a: &dyn Array, name: &str| -> Result<Vec<Option<[f64; 2]>>> {
        let list = a
            .as_fixed_size_list_opt()
            .filter(|l| l.value_length() == 2)
            .ok_or_else(|| bad_column(name))?;
        (0..list.len())
            .map(|k| {
                if list.is_null(k) {
                    return Ok(None);
                }
                let v = list.value(k);
                let v = (v.as_primitive_opt::<Float64Type>())
                    .filter(|v| v.len() == 2 && v.null_count() == 0)
                    .ok_or_else(|| bad_column(name))?;
                Ok(Some([v.value(0), v.value(1)]))
            })
            .collect()
    };
    let scales = pairs(scale.as_ref(), RAW_SCALE)?;
    let lists = values
        .as_list_opt::<i32>()
        .ok_or_else(|| bad_column(RAW_VALUES))?;
    (0..batch.num_rows())
        .map(|r| {
            let (Some(scale), false) = (scales[r], lists.is_null(r)) else {
                return Ok(None);
            };
            let values = pairs(lists.value(r).as_ref(), RAW_VALUES)?;
            Ok(Some(RawAction {
                scale,
                values: (values.into_iter().collect::<Option<_>>())
                    .ok_or_else(|| bad_column(RAW_VALUES))?,
            }))
        })
        .collect()
}

/// Reads `sources.parquet` rows back.
pub fn sources_from_batch(batch: &RecordBatch) -> Result<Vec<Source>> {
    let s = |name: &str| -> Result<&StringArray> {
        column(batch, name)?
            .as_string_opt::<i32>()
            .ok_or_else(|| bad_column(name))
    };
    let i = |name: &str| -> Result<&Int64Array> {
        column(batch, name)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad_column(name))
    };
    let (file, key, it, ity, at, aty, split, opts) = (
        s("file")?,
        s("key")?,
        s("image_topic")?,
        s("image_type")?,
        s("action_topic")?,
        s("action_type")?,
        s("split_reason")?,
        s("options_json")?,
    );
    let (start, end) = (i("start_log_time_ns")?, i("end_log_time_ns")?);
    let raw = raw_actions(batch)?;
    (0..batch.num_rows())
        .zip(raw)
        .map(|(r, raw_action)| {
            Ok(Source {
                file: file.value(r).into(),
                key: key.value(r).into(),
                image_topic: it.value(r).into(),
                image_type: ity.value(r).into(),
                action_topic: at.value(r).into(),
                action_type: aty.value(r).into(),
                start_log_time_ns: start.value(r),
                end_log_time_ns: end.value(r),
                split_reason: SplitReason::parse(split.value(r))
                    .ok_or_else(|| bad_column("split_reason"))?,
                options_json: opts.value(r).into(),
                raw_action,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source(file: &str, raw_action: Option<RawAction>) -> Source {
        Source {
            file: file.into(),
            key: format!("{file}-key"),
            image_topic: "/cam".into(),
            image_type: "sensor_msgs/msg/Image".into(),
            action_topic: "/cmd_vel".into(),
            action_type: "geometry_msgs/msg/Twist".into(),
            start_log_time_ns: 1,
            end_log_time_ns: 2,
            split_reason: SplitReason::Stop,
            options_json: "{}".into(),
            raw_action,
        }
    }

    fn frame(action: [f32; 2]) -> EncodedFrame {
        EncodedFrame {
            png: vec![1, 2, 3],
            action,
            log_time_ns: 7,
            weight: None,
        }
    }

    fn placed() -> Placement {
        Placement {
            episode_index: 0,
            first_index: 0,
            first_frame: 0,
            fps: 10,
        }
    }

    /// A NaN or infinite action would train a NaN policy: the reader names the column and row.
    #[test]
    fn frames_with_an_action_that_is_not_a_number_are_refused() {
        let schema = frame_schema((4, 4), false);
        let good = frames_batch(&schema, &[frame([0.5, -0.1])], placed()).expect("batch");
        assert_eq!(
            frame_rows(&good, true).expect("rows")[0].action,
            [0.5, -0.1]
        );
        for bad in [f32::NAN, f32::INFINITY] {
            let frames = [frame([0.5, 0.0]), frame([0.0, bad])];
            let batch = frames_batch(&schema, &frames, placed()).expect("batch");
            let e = frame_rows(&batch, false).expect_err("refused").to_string();
            assert!(e.contains("action") && e.contains("row 1"), "{e}");
        }
        // A null image (stored by path elsewhere) says so, not "bad PNG".
        let image = StructArray::try_new(
            image_fields(),
            vec![
                Arc::new(BinaryArray::from(vec![None::<&[u8]>])),
                Arc::new(StringArray::from(vec![Some("frames/0.png")])),
            ],
            None,
        )
        .expect("image");
        let mut columns = good.columns().to_vec();
        columns[0] = Arc::new(image);
        let by_path = RecordBatch::try_new(schema.clone(), columns).expect("batch");
        let e = frame_rows(&by_path, true).expect_err("refused").to_string();
        assert!(e.contains("stored by path"), "{e}");
    }

    fn episode(stats: FeatureStats) -> EpisodeMeta {
        EpisodeMeta {
            episode_index: 0,
            tasks: vec!["drive".into()],
            length: 3,
            dataset_from_index: 0,
            dataset_to_index: 3,
            data_chunk_index: 0,
            data_file_index: 0,
            stats: BTreeMap::from([(col::ACTION.to_string(), stats)]),
        }
    }

    /// Statistics of unequal lengths or a broken count are an error naming the row, not a
    /// panic when they are pooled; an older table without some statistics reads without them.
    #[test]
    fn episode_statistics_that_cannot_be_pooled_are_refused() {
        let stats = |dims: usize| FeatureStats {
            min: vec![0.0; dims],
            max: vec![1.0; dims],
            mean: vec![0.5; dims],
            std: vec![0.1; dims],
            count: 3,
            quantiles: std::array::from_fn(|_| vec![0.5; dims]),
        };
        let features = meta::features((4, 4), false);
        let good = episodes_batch(&[episode(stats(2))], &features).expect("batch");
        let back = episodes_from_batch(&good).expect("episodes");
        assert_eq!(back[0].stats[col::ACTION], stats(2));

        let mut short = stats(2);
        short.quantiles[1] = vec![0.5];
        let e = episodes_from_batch(&episodes_batch(&[episode(short)], &features).expect("batch"))
            .expect_err("refused")
            .to_string();
        assert!(e.contains("row 0") && e.contains("unequal lengths"), "{e}");
        let mut nan = stats(2);
        nan.mean[0] = f64::NAN;
        assert!(
            episodes_from_batch(&episodes_batch(&[episode(nan)], &features).expect("batch"))
                .is_err()
        );
        assert!(FeatureStats::aggregate([&stats(2), &stats(1)]).is_none());

        // An older writer's table without the quantiles: the statistics are left out.
        let keep: Vec<usize> = (0..good.num_columns())
            .filter(|&i| !good.schema().field(i).name().contains("/q"))
            .collect();
        let older = good.project(&keep).expect("project");
        let back = episodes_from_batch(&older).expect("older episodes");
        assert!(!back[0].stats.contains_key(col::ACTION));

        // An empty list of counts: an error, not a panic on its first value.
        let count = meta::stats_column(col::ACTION, "count");
        let i = good.schema().index_of(&count).expect("count column");
        let mut columns = good.columns().to_vec();
        columns[i] = Arc::new(list_i64(std::iter::once(vec![])));
        let mut fields: Vec<Field> = (good.schema().fields().iter())
            .map(|f| f.as_ref().clone())
            .collect();
        fields[i] = Field::new(&count, columns[i].data_type().clone(), true);
        let broken = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).expect("batch");
        let e = episodes_from_batch(&broken)
            .expect_err("refused")
            .to_string();
        assert!(e.contains("count") && e.contains("row 0"), "{e}");
    }

    /// Raw commands survive a Parquet file unchanged, episode by episode, beside sources that
    /// have none; a table without the columns (an older dataset) reads as `None`.
    #[test]
    fn raw_actions_round_trip_through_sources_parquet() {
        let twist = RawAction {
            scale: [0.8, 1.0],
            values: vec![[1.6, -0.25], [0.0, 3.5], [-0.4, 0.0]],
        };
        let sources = vec![
            source("a.mcap", Some(twist)),
            source("b.mcap", None),
            source(
                "c.mcap",
                Some(RawAction {
                    scale: [1.0, 1.0],
                    values: vec![],
                }),
            ),
        ];
        let tmp = tempfile::tempdir().expect("tmp");
        let path = tmp.path().join("sources.parquet");
        crate::io::write_parquet(&path, &[sources_batch(&sources).expect("batch")]).expect("write");
        let back: Vec<Source> = crate::io::read_parquet(&path, None)
            .expect("read")
            .iter()
            .flat_map(|b| sources_from_batch(b).expect("sources"))
            .collect();
        assert_eq!(back, sources);

        let batch = sources_batch(&sources).expect("batch");
        let older = batch
            .project(&(0..batch.num_columns() - 2).collect::<Vec<_>>())
            .expect("project");
        let back = sources_from_batch(&older).expect("older sources");
        assert!(back.iter().all(|s| s.raw_action.is_none()));
        // A later slice of the table reads the rows it holds.
        let tail = sources_from_batch(&batch.slice(1, 2)).expect("slice");
        assert_eq!(tail, sources[1..]);
    }
}
