//! A Parquet file read as rows of named columns, with the conversions LeRobot's columns need:
//! integers, floats, and vectors stored as fixed-size or variable lists (datasets converted
//! from v2.1 have the latter).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;

/// The rows of one Parquet file.
pub struct Table {
    pub path: PathBuf,
    pub names: Vec<String>,
    pub rows: Vec<Vec<Field>>,
}

impl Table {
    pub fn read(path: &Path) -> Result<Table> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot open", path.display()))?;
        let reader = SerializedFileReader::new(file)
            .with_context(|| format!("{}: not a Parquet file", path.display()))?;
        let names = reader
            .metadata()
            .file_metadata()
            .schema()
            .get_fields()
            .iter()
            .map(|f| f.name().to_string())
            .collect();
        let mut rows = Vec::with_capacity(reader.metadata().file_metadata().num_rows() as usize);
        let iter = reader
            .get_row_iter(None)
            .with_context(|| format!("{}: cannot read its rows", path.display()))?;
        for (i, row) in iter.enumerate() {
            let row = row.with_context(|| format!("{}: row {i} cannot be read", path.display()))?;
            rows.push(row.into_columns().into_iter().map(|(_, f)| f).collect());
        }
        Ok(Table {
            path: path.to_path_buf(),
            names,
            rows,
        })
    }

    /// Index of column `name`.
    pub fn column(&self, name: &str) -> Result<usize> {
        self.names.iter().position(|n| n == name).with_context(|| {
            format!(
                "{}: no column {name:?} (it has {})",
                self.path.display(),
                self.names.join(", ")
            )
        })
    }

    /// The integer in column `col` of row `row`.
    pub fn int(&self, row: usize, col: usize) -> Result<i64> {
        match &self.rows[row][col] {
            Field::Long(v) => Ok(*v),
            Field::Int(v) => Ok(*v as i64),
            Field::Short(v) => Ok(*v as i64),
            Field::UInt(v) => Ok(*v as i64),
            Field::ULong(v) if *v <= i64::MAX as u64 => Ok(*v as i64),
            other => bail!(
                "{}: row {row} of {} is {}, expected an integer",
                self.path.display(),
                self.names[col],
                describe(other)
            ),
        }
    }

    /// The float in column `col` of row `row`.
    pub fn float(&self, row: usize, col: usize) -> Result<f64> {
        match &self.rows[row][col] {
            Field::Double(v) => Ok(*v),
            Field::Float(v) => Ok(*v as f64),
            other => bail!(
                "{}: row {row} of {} is {}, expected a number",
                self.path.display(),
                self.names[col],
                describe(other)
            ),
        }
    }

    /// Appends the values of column `col` of row `row` (a number or a list of numbers) as f32
    /// and returns how many there were.
    pub fn push_values(&self, row: usize, col: usize, out: &mut Vec<f32>) -> Result<usize> {
        let before = out.len();
        flatten(&self.rows[row][col], out).with_context(|| {
            format!(
                "{}: row {row} of {} cannot be read as numbers",
                self.path.display(),
                self.names[col]
            )
        })?;
        Ok(out.len() - before)
    }
}

fn flatten(field: &Field, out: &mut Vec<f32>) -> Result<()> {
    match field {
        Field::Float(v) => out.push(*v),
        Field::Double(v) => out.push(*v as f32),
        Field::Long(v) => out.push(*v as f32),
        Field::Int(v) => out.push(*v as f32),
        Field::ListInternal(list) => {
            for e in list.elements() {
                flatten(e, out)?;
            }
        }
        other => bail!("it holds {}", describe(other)),
    }
    Ok(())
}

fn describe(f: &Field) -> String {
    match f {
        Field::Null => "null".into(),
        Field::Str(s) => format!("the string {s:?}"),
        Field::ListInternal(_) => "a list".into(),
        Field::Group(_) => "a struct".into(),
        Field::MapInternal(_) => "a map".into(),
        other => format!("{other:?}"),
    }
}
