//! The evaluation's tables: the paper's columns (Table II) as markdown for reading and
//! CSV for tools, and the errors binned by distance as CSV.

use crate::metrics::Metrics;
use super::Row;

/// The paper's columns, in its order and spelling.
pub const COLUMNS: [&str; 10] = ["Model", "Train", "Test", "imae", "irmse", "thacc1.05", "thacc1.15", "thacc1.25", "thacc1.56", "thacc1.95"];

/// The header of `distance.csv`.
pub const DISTANCE_COLUMNS: [&str; 6] = ["Model", "from_m", "to_m", "count", "imae", "irmse"];

/// A markdown table cell: `|` escaped, line breaks as spaces.
pub(crate) fn md_cell(text: &str) -> String {
    text.replace('|', "\\|").replace(['\n', '\r'], " ")
}

/// A CSV field (RFC 4180): quoted where it holds a comma, a quote or a line break.
pub(crate) fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

fn names(row: &Row) -> [&str; 3] {
    [&row.model, &row.train, &row.test]
}

/// The rows as a markdown table with the paper's columns, metrics to 5 decimals as
/// the paper prints them (m⁻¹ for imae and irmse).
pub fn markdown(rows: &[Row]) -> String {
    let mut out = format!("| {} |\n|{}\n", COLUMNS.join(" | "), "---|".repeat(COLUMNS.len()));
    for row in rows {
        let mut cells: Vec<String> = names(row).iter().map(|s| md_cell(s)).collect();
        cells.extend(row.metrics.columns().iter().map(|v| format!("{v:.5}")));
        out += &format!("| {} |\n", cells.join(" | "));
    }
    out
}

/// The rows as CSV with the paper's columns; the metrics at full precision (each
/// number reads back to the same f64), so tools can round as they like.
pub fn csv(rows: &[Row]) -> String {
    let mut out = COLUMNS.join(",") + "\n";
    for row in rows {
        let mut fields: Vec<String> = names(row).iter().map(|s| csv_field(s)).collect();
        fields.extend(row.metrics.columns().iter().map(|v| v.to_string()));
        out += &(fields.join(",") + "\n");
    }
    out
}

/// Per row and non-empty distance bin: the bin's depth range 1/d_hq in metres, its
/// valid pixels, iMAE and iRMSE (m⁻¹).
pub fn distance_csv(rows: &[Row]) -> String {
    let mut out = DISTANCE_COLUMNS.join(",") + "\n";
    for row in rows {
        for bin in row.distance.bins() {
            let m: &Metrics = bin.metrics;
            out += &format!("{},{},{},{},{},{}\n", csv_field(&row.model), bin.from, bin.to, m.count(), m.imae(), m.irmse());
        }
    }
    out
}

/// iMAE against the bins' centres, one series per row (for `distance.png`).
pub fn distance_series(rows: &[Row]) -> Vec<(&str, Vec<(f64, f64)>)> {
    rows.iter().map(|row| (row.model.as_str(), row.distance.bins().iter().map(|b| (0.5 * (b.from + b.to), b.metrics.imae())).collect())).collect()
}

#[cfg(test)]
mod tests {
    use crate::metrics::DistanceMetrics;
    use super::*;

    #[test]
    fn tables_have_the_papers_columns_and_quote_names() {
        let mut metrics = Metrics::default();
        metrics.add(&[0.5, 0.0], &[0.5, 0.25]);
        let mut distance = DistanceMetrics::new(2.0);
        distance.add(&[0.5, 0.0], &[0.5, 0.25]);
        let rows = [Row { model: "m (tiny, none, off)".into(), train: "a|b".into(), test: "views (test)".into(), metrics, distance }];
        let md = markdown(&rows);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "| Model | Train | Test | imae | irmse | thacc1.05 | thacc1.15 | thacc1.25 | thacc1.56 | thacc1.95 |");
        assert_eq!(lines[2], "| m (tiny, none, off) | a\\|b | views (test) | 0.12500 | 0.17678 | 0.50000 | 0.50000 | 0.50000 | 0.50000 | 0.50000 |");
        let csv = csv(&rows);
        assert_eq!(csv.lines().next().unwrap(), "Model,Train,Test,imae,irmse,thacc1.05,thacc1.15,thacc1.25,thacc1.56,thacc1.95");
        assert!(csv.lines().nth(1).unwrap().starts_with("\"m (tiny, none, off)\",a|b,views (test),0.125,"), "{csv}");
        assert_eq!(distance_csv(&rows), "Model,from_m,to_m,count,imae,irmse\n\"m (tiny, none, off)\",2,4,1,0,0\n\"m (tiny, none, off)\",4,6,1,0.25,0.25\n");
    }
}
