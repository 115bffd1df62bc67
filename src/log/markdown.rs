//! The one Markdown table of servo's `.md` files and printed tables (`aggregate.md`,
//! `compare.md`, `estimate.md`): a header row, a `---|` rule, one row a line.

/// The table of `header` and `rows` (cells already formatted; a row has as many as the header).
pub fn table<R, C>(header: &[&str], rows: R) -> String
where
    R: IntoIterator<Item = C>,
    C: IntoIterator,
    C::Item: AsRef<str>,
{
    let mut out = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for row in rows {
        let cells: Vec<String> = row.into_iter().map(|c| c.as_ref().to_string()).collect();
        debug_assert_eq!(cells.len(), header.len(), "a row of the table's width");
        out += &format!("| {} |\n", cells.join(" | "));
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_table_has_its_header_rule_and_rows() {
        let t = super::table(&["law", "n"], [["proposed", "3"], ["pbvs", "-"]]);
        assert_eq!(
            t,
            "| law | n |\n|---|---|\n| proposed | 3 |\n| pbvs | - |\n"
        );
        assert_eq!(
            super::table(&["a"], Vec::<[&str; 1]>::new()),
            "| a |\n|---|\n"
        );
    }
}
