//! Column buffers: per-step rows of one entity are collected and sent as one chunk
//! (`send_columns`) every few dozen steps, instead of one `log` call per entity and step
//! (which costs ~15 µs each in Rerun 0.36 and would dominate a run).

use super::RecordError;
use rerun::log::TimeColumn;
use rerun::{EntityPath, RecordingStream, RecordingStreamError, SerializedComponentColumn};

/// What one kind of entity buffers per row; turned into component columns on flush.
pub(crate) trait Rows: Default {
    /// The buffered rows as partitioned component columns; empties the buffer.
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>>;
}

/// Buffered rows of one entity on the `step` and `sim_time` timelines.
pub(crate) struct Series<R: Rows> {
    path: EntityPath,
    steps: Vec<i64>,
    times_secs: Vec<f64>,
    rows: R,
}

impl<R: Rows> Series<R> {
    pub fn new(path: EntityPath) -> Self {
        Self {
            path,
            steps: Vec::new(),
            times_secs: Vec::new(),
            rows: R::default(),
        }
    }

    pub fn path(&self) -> &EntityPath {
        &self.path
    }

    /// Starts a row at `step` / `time_secs`; the caller pushes exactly one row's data.
    pub fn row(&mut self, step: u64, time_secs: f64) -> &mut R {
        self.steps.push(step as i64);
        self.times_secs.push(time_secs);
        &mut self.rows
    }

    /// Sends the buffered rows as one chunk (nothing if empty).
    pub fn flush(&mut self, rec: &RecordingStream) -> Result<(), RecordError> {
        if self.steps.is_empty() {
            return Ok(());
        }
        let fail = |reason: RecordingStreamError| RecordError::Log {
            entity: self.path.to_string(),
            reason,
        };
        let columns = self
            .rows
            .take_columns()
            .map_err(|e| fail(RecordingStreamError::from(e)))?;
        let index = [
            TimeColumn::new_sequence("step", self.steps.drain(..)),
            TimeColumn::new_duration_secs("sim_time", self.times_secs.drain(..)),
        ];
        rec.send_columns(self.path.clone(), index, columns)
            .map_err(fail)
    }
}

/// One scalar per row.
#[derive(Default)]
pub(crate) struct ScalarRows(Vec<f64>);

impl Rows for ScalarRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        Ok(rerun::Scalars::new(std::mem::take(&mut self.0))
            .columns_of_unit_batches()?
            .collect())
    }
}

impl Series<ScalarRows> {
    /// Adds a value unless it is NaN or infinite (a gap in the plot instead).
    pub fn push(&mut self, step: u64, time_secs: f64, value: f64) {
        if value.is_finite() {
            self.row(step, time_secs).0.push(value);
        }
    }
}

/// A variable number of 2D points per row, optionally with a colour per point.
#[derive(Default)]
pub(crate) struct Points2DRows {
    positions: Vec<[f32; 2]>,
    colors: Vec<[u8; 3]>,
    lengths: Vec<usize>,
}

impl Points2DRows {
    /// One row; `colors` empty or as long as `positions`.
    pub fn push(&mut self, positions: impl IntoIterator<Item = ([f32; 2], Option<[u8; 3]>)>) {
        let before = self.positions.len();
        for (p, c) in positions {
            self.positions.push(p);
            if let Some(c) = c {
                self.colors.push(c);
            }
        }
        self.lengths.push(self.positions.len() - before);
    }
}

impl Rows for Points2DRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        let lengths = std::mem::take(&mut self.lengths);
        let mut points = rerun::Points2D::new(std::mem::take(&mut self.positions));
        let colors = std::mem::take(&mut self.colors);
        if !colors.is_empty() {
            points = points.with_colors(colors);
        }
        Ok(points.columns(lengths)?.collect())
    }
}

/// A variable number of 3D points per row.
#[derive(Default)]
pub(crate) struct Points3DRows {
    positions: Vec<[f32; 3]>,
    lengths: Vec<usize>,
}

impl Points3DRows {
    pub fn push(&mut self, positions: &[[f32; 3]]) {
        self.positions.extend_from_slice(positions);
        self.lengths.push(positions.len());
    }
}

impl Rows for Points3DRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        let lengths = std::mem::take(&mut self.lengths);
        Ok(rerun::Points3D::new(std::mem::take(&mut self.positions))
            .columns(lengths)?
            .collect())
    }
}

/// A variable number of 3D line strips per row.
#[derive(Default)]
pub(crate) struct Strips3DRows {
    strips: Vec<Vec<[f32; 3]>>,
    lengths: Vec<usize>,
}

impl Strips3DRows {
    pub fn push(&mut self, strips: impl IntoIterator<Item = Vec<[f32; 3]>>) {
        let before = self.strips.len();
        self.strips.extend(strips);
        self.lengths.push(self.strips.len() - before);
    }
}

impl Rows for Strips3DRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        let lengths = std::mem::take(&mut self.lengths);
        Ok(rerun::LineStrips3D::new(std::mem::take(&mut self.strips))
            .columns(lengths)?
            .collect())
    }
}

/// One rigid transform (translation + quaternion `xyzw`) per row.
#[derive(Default)]
pub(crate) struct PoseRows {
    translations: Vec<[f32; 3]>,
    quaternions: Vec<rerun::Quaternion>,
}

impl PoseRows {
    pub fn push(&mut self, translation: [f32; 3], quaternion_xyzw: [f32; 4]) {
        self.translations.push(translation);
        self.quaternions
            .push(rerun::Quaternion::from_xyzw(quaternion_xyzw));
    }
}

impl Rows for PoseRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        Ok(rerun::Transform3D::update_fields()
            .with_many_translation(std::mem::take(&mut self.translations))
            .with_many_quaternion(std::mem::take(&mut self.quaternions))
            .columns_of_unit_batches()?
            .collect())
    }
}

/// One tensor per row.
#[derive(Default)]
pub(crate) struct TensorRows(Vec<rerun::TensorData>);

impl TensorRows {
    pub fn push(&mut self, tensor: rerun::TensorData) {
        self.0.push(tensor);
    }
}

impl Rows for TensorRows {
    fn take_columns(&mut self) -> rerun::SerializationResult<Vec<SerializedComponentColumn>> {
        Ok(rerun::Tensor::update_fields()
            .with_many_data(std::mem::take(&mut self.0))
            .columns_of_unit_batches()?
            .collect())
    }
}
