//! Scene errors that point at the file, line, column and field at fault.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// One step of a path to a field: a table key or an array index.
#[derive(Debug, Clone, PartialEq)]
pub enum Seg {
    /// A table key.
    Key(&'static str),
    /// An array index.
    Index(usize),
}

/// A path like `plane[1].vertices[2]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FieldPath(pub Vec<Seg>);

impl FieldPath {
    /// This path with `.k` appended.
    pub fn key(&self, k: &'static str) -> Self {
        let mut p = self.clone();
        p.0.push(Seg::Key(k));
        p
    }

    /// This path with `[i]` appended.
    pub fn index(&self, i: usize) -> Self {
        let mut p = self.clone();
        p.0.push(Seg::Index(i));
        p
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, seg) in self.0.iter().enumerate() {
            match seg {
                Seg::Key(k) if i == 0 => write!(f, "{k}")?,
                Seg::Key(k) => write!(f, ".{k}")?,
                Seg::Index(n) => write!(f, "[{n}]")?,
            }
        }
        Ok(())
    }
}

/// A scene that cannot be loaded, with where and why.
#[derive(Debug, Clone)]
pub struct SceneError {
    /// The scene file.
    pub file: PathBuf,
    /// 1-based line and column of the offending text (0 when the file could not be read).
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// The field at fault, e.g. `plane[1].vertices`; empty for syntax errors.
    pub field: String,
    /// What is wrong and what to do.
    pub message: String,
    /// The source line, shown under the message.
    pub source_line: String,
}

impl SceneError {
    /// An error at a byte range of the source text.
    pub fn at(
        file: &Path,
        source: &str,
        span: Range<usize>,
        field: String,
        message: String,
    ) -> Self {
        let start = span.start.min(source.len());
        let line_start = source[..start].rfind('\n').map_or(0, |i| i + 1);
        let line = source[..start].matches('\n').count() + 1;
        let column = source[line_start..start].chars().count() + 1;
        let source_line = source[line_start..]
            .lines()
            .next()
            .unwrap_or("")
            .to_string();
        Self {
            file: file.to_path_buf(),
            line,
            column,
            field,
            message,
            source_line,
        }
    }

    /// A change made through the API ([`super::Scene::with_start`], [`super::Scene::with`])
    /// that the scene `scene` refuses, at `field`.
    pub fn edit(scene: &str, field: &str, message: String) -> Self {
        Self {
            file: PathBuf::from(format!("{scene} (changed)")),
            line: 0,
            column: 0,
            field: field.to_string(),
            message,
            source_line: String::new(),
        }
    }

    /// An error for a file that could not be read at all.
    pub fn unreadable(file: &Path, message: String) -> Self {
        Self {
            file: file.to_path_buf(),
            line: 0,
            column: 0,
            field: String::new(),
            message,
            source_line: String::new(),
        }
    }
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            return write!(f, "{}: {}", self.file.display(), self.message);
        }
        write!(f, "{}:{}:{}: ", self.file.display(), self.line, self.column)?;
        if !self.field.is_empty() {
            write!(f, "{}: ", self.field)?;
        }
        write!(f, "{}", self.message)?;
        if !self.source_line.is_empty() {
            let pad = " ".repeat(self.column.saturating_sub(1));
            write!(f, "\n  | {}\n  | {pad}^", self.source_line)?;
        }
        Ok(())
    }
}

impl std::error::Error for SceneError {}

/// Finds the source span of a field path in a parsed TOML document, falling back to the
/// deepest parent that exists (line 1 when nothing matches).
pub fn locate(doc: &toml_edit::ImDocument<&str>, path: &FieldPath) -> Range<usize> {
    use toml_edit::{Item, Value};
    #[derive(Clone, Copy)]
    enum Node<'a> {
        Item(&'a Item),
        Table(&'a toml_edit::Table),
        Value(&'a Value),
    }
    let mut best = 0..0;
    let mut node = Node::Table(doc.as_table());
    for seg in &path.0 {
        let next = match (node, seg) {
            (Node::Table(t), Seg::Key(k)) => t.get(k).map(Node::Item),
            (Node::Item(Item::Table(t)), Seg::Key(k)) => t.get(k).map(Node::Item),
            (Node::Item(Item::ArrayOfTables(a)), Seg::Index(i)) => a.get(*i).map(Node::Table),
            (Node::Item(Item::Value(v)) | Node::Value(v), s) => match (v, s) {
                (Value::Array(a), Seg::Index(i)) => a.get(*i).map(Node::Value),
                (Value::InlineTable(t), Seg::Key(k)) => t.get(k).map(Node::Value),
                _ => None,
            },
            _ => None,
        };
        let Some(next) = next else { break };
        let span = match &next {
            Node::Item(it) => it.span(),
            Node::Table(t) => t.span(),
            Node::Value(v) => v.span(),
        };
        if let Some(s) = span {
            best = s;
        }
        node = next;
    }
    best
}

/// The dotted path (`camera.width`, `plane[2].features`) of the innermost key whose value
/// holds byte `offset` of the scene text: the field a type error is about ("" when none).
pub fn field_at(doc: &toml_edit::ImDocument<&str>, offset: usize) -> String {
    use toml_edit::{Item, Value};
    fn contains(span: Option<Range<usize>>, offset: usize) -> bool {
        span.is_some_and(|s| s.start <= offset && offset < s.end.max(s.start + 1))
    }
    fn in_value(v: &Value, offset: usize, path: &mut String) {
        match v {
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    if contains(x.span(), offset) {
                        path.push_str(&format!("[{i}]"));
                        return in_value(x, offset, path);
                    }
                }
            }
            Value::InlineTable(t) => {
                for (k, x) in t.iter() {
                    if contains(x.span(), offset) {
                        path.push('.');
                        path.push_str(k);
                        return in_value(x, offset, path);
                    }
                }
            }
            _ => {}
        }
    }
    fn in_table(t: &toml_edit::Table, offset: usize, path: &mut String) -> bool {
        for (k, item) in t.iter() {
            let at = |path: &mut String| {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
            };
            match item {
                Item::Value(v) if contains(v.span(), offset) => {
                    at(path);
                    in_value(v, offset, path);
                    return true;
                }
                Item::Table(sub) => {
                    let mut p = path.clone();
                    at(&mut p);
                    if in_table(sub, offset, &mut p) {
                        *path = p;
                        return true;
                    }
                }
                Item::ArrayOfTables(a) => {
                    for (i, sub) in a.iter().enumerate() {
                        let mut p = path.clone();
                        at(&mut p);
                        p.push_str(&format!("[{i}]"));
                        if in_table(sub, offset, &mut p) {
                            *path = p;
                            return true;
                        }
                    }
                }
                _ => {}
            }
        }
        false
    }
    let mut path = String::new();
    if in_table(doc.as_table(), offset, &mut path) {
        path
    } else {
        String::new()
    }
}
