//! Training runs side by side: each run's validation iMAE and δ < 1.05 at every
//! validation step (from its `metrics.csv`), as one markdown table and one plot, with
//! each run's steps and median time a step: how configurations, seeds or rigs compare
//! at equal steps, also while they still run.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// One run's validation curve.
#[derive(Clone, Debug, PartialEq)]
pub struct RunCurve {
    pub name: String,
    /// Steps in `metrics.csv`.
    pub steps: usize,
    pub median_seconds: f64,
    pub total_seconds: f64,
    /// (step, validation iMAE, validation δ < 1.05) at every validation step.
    pub validation: Vec<(u64, f64, f64)>,
}

const COLUMNS: [&str; 4] = ["step", "seconds", "val_imae", "val_thacc1.05"];

/// Reads `RUN/metrics.csv`; the run is named `name`, or by its folder.
pub fn read(run: &Path, name: Option<&str>) -> Result<RunCurve> {
    let path = run.join("metrics.csv");
    let text = crate::files::read_text(&path, "training metrics")?;
    parse(&text, &path, name.map(str::to_string).unwrap_or_else(|| run.file_name().map_or_else(|| run.display().to_string(), |n| n.to_string_lossy().into_owned())))
}

fn parse(text: &str, path: &Path, name: String) -> Result<RunCurve> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let at = |column: &str| header.iter().position(|h| *h == column).ok_or_else(|| Error::file(path, format!("no column `{column}` in the header: expected a `mvrefine train` metrics.csv")));
    let [step, seconds, imae, thacc] = [at(COLUMNS[0])?, at(COLUMNS[1])?, at(COLUMNS[2])?, at(COLUMNS[3])?];
    let mut times = Vec::new();
    let mut validation = Vec::new();
    for (row, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let number = |column: usize| -> Result<Option<f64>> {
            match fields.get(column).copied().unwrap_or_default() {
                "" => Ok(None),
                f => f.parse().map(Some).map_err(|_| Error::file(path, format!("row {}: field `{}` is {f:?}: expected a number", row + 2, header[column]))),
            }
        };
        let s = number(step)?.ok_or_else(|| Error::file(path, format!("row {}: field `step` is empty", row + 2)))?;
        times.extend(number(seconds)?);
        if let (Some(i), Some(t)) = (number(imae)?, number(thacc)?) {
            validation.push((s as u64, i, t));
        }
    }
    let total_seconds = times.iter().sum();
    times.sort_by(f64::total_cmp);
    let median_seconds = times.get(times.len() / 2).copied().unwrap_or(f64::NAN);
    Ok(RunCurve { name, steps: times.len(), median_seconds, total_seconds, validation })
}

/// Validation iMAE (and δ < 1.05) at every step any run validated, a column per run.
pub fn markdown(runs: &[RunCurve]) -> String {
    let mut steps: Vec<u64> = runs.iter().flat_map(|r| r.validation.iter().map(|v| v.0)).collect();
    steps.sort_unstable();
    steps.dedup();
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    let mut out = format!("Validation iMAE (δ < 1.05) at each step:\n\n| step | {} |\n|---|{}\n", names.join(" | "), "---|".repeat(runs.len()));
    for s in steps {
        let cells: Vec<String> = runs.iter().map(|r| r.validation.iter().find(|v| v.0 == s).map_or_else(|| "".to_string(), |v| format!("{:.5} ({:.3})", v.1, v.2))).collect();
        out += &format!("| {s} | {} |\n", cells.join(" | "));
    }
    out += "\n| run | steps | median s a step |\n|---|---|---|\n";
    for r in runs {
        out += &format!("| {} | {} | {:.2} |\n", r.name, r.steps, r.median_seconds);
    }
    out
}

/// The validation iMAE curves in one plot (PNG, written atomically).
pub fn plot(runs: &[RunCurve], path: &Path) -> Result<()> {
    let series: Vec<(&str, Vec<(f64, f64)>)> = runs.iter().map(|r| (r.name.as_str(), r.validation.iter().map(|v| (v.0 as f64, v.1)).collect())).collect();
    crate::plot::line_plot(path, "validation iMAE", "step", "iMAE (1/m)", &series, false)
}

/// Writes `runs.md` and `validation.png` into `out`.
pub fn write(out: &Path, runs: &[RunCurve]) -> Result<PathBuf> {
    crate::files::create_dir_all(out)?;
    plot(runs, &out.join("validation.png"))?;
    crate::files::write_atomically(&out.join("runs.md"), markdown(runs).as_bytes())?;
    Ok(out.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = "step,total,data,gradient,consistency,regulariser,lr,grad_norm,seconds,val_imae,val_irmse,val_thacc1.05,val_thacc1.15,val_thacc1.25,val_thacc1.56,val_thacc1.95\n\
        1,0.1,0,0,0,0,0.0001,1,3.0,,,,,,,\n\
        2,0.1,0,0,0,0,0.0001,1,5.0,0.02,0.05,0.7,0.8,0.9,0.95,0.99\n\
        3,0.1,0,0,0,0,0.0001,1,4.0,,,,,,,\n\
        4,0.1,0,0,0,0,0.0001,1,4.5,0.015,0.04,0.75,0.8,0.9,0.95,0.99\n";

    #[test]
    fn reads_the_validation_steps_and_puts_runs_side_by_side() {
        let a = parse(CSV, Path::new("a/metrics.csv"), "a".into()).unwrap();
        assert_eq!((a.steps, a.median_seconds, a.total_seconds, a.validation.clone()), (4, 4.5, 16.5, vec![(2, 0.02, 0.7), (4, 0.015, 0.75)]));
        let b = RunCurve { name: "b".into(), steps: 2, median_seconds: 1.0, total_seconds: 2.0, validation: vec![(2, 0.03, 0.6)] };
        let md = markdown(&[a, b]);
        assert!(md.contains("| 2 | 0.02000 (0.700) | 0.03000 (0.600) |"), "{md}");
        assert!(md.contains("| 4 | 0.01500 (0.750) |  |"), "a step only one run has reached: an empty cell\n{md}");
        assert!(md.contains("| a | 4 | 4.50 |"), "{md}");
    }

    #[test]
    fn a_file_that_is_no_metrics_csv_names_the_file_the_row_and_the_field() {
        let err = parse("step,loss\n1,2\n", Path::new("r/metrics.csv"), "r".into()).unwrap_err().to_string();
        assert!(err.contains("r/metrics.csv") && err.contains("`seconds`"), "{err}");
        let bad = CSV.replace("4.5,0.015", "4.5,zero");
        let err = parse(&bad, Path::new("r/metrics.csv"), "r".into()).unwrap_err().to_string();
        assert!(err.contains("row 5") && err.contains("`val_imae`") && err.contains("\"zero\""), "{err}");
    }
}
