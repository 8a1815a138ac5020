//! A reader for the subset of YAML that OpenCV's `cv::FileStorage` writes
//! (`%YAML:1.0` header, block mappings and sequences, flow sequences that may
//! span lines, quoted scalars and `!!opencv-matrix` nodes). It exists because
//! generic YAML parsers reject OpenCV's `%YAML:1.0` directive and tags.
//!
//! Every error carries the 1-based line number it was found on.

use std::fmt;

/// A parsed node.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    Scalar {
        text: String,
        line: usize,
    },
    Seq {
        items: Vec<Node>,
        line: usize,
    },
    Map {
        entries: Vec<(String, Node)>,
        line: usize,
    },
    /// An `!!opencv-matrix` (row-major data).
    Matrix {
        rows: usize,
        cols: usize,
        data: Vec<f64>,
        line: usize,
    },
}

impl Node {
    pub fn line(&self) -> usize {
        match self {
            Node::Scalar { line, .. }
            | Node::Seq { line, .. }
            | Node::Map { line, .. }
            | Node::Matrix { line, .. } => *line,
        }
    }

    pub fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map { entries, .. } => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    pub fn keys(&self) -> Vec<&str> {
        match self {
            Node::Map { entries, .. } => entries.iter().map(|(k, _)| k.as_str()).collect(),
            _ => Vec::new(),
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Node::Scalar { text, .. } => Some(text),
            _ => None,
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Node::Scalar { text, .. } => parse_number(text),
            _ => None,
        }
    }

    /// A matrix node, or a sequence of numbers (read as a 1×n matrix).
    pub fn as_matrix(&self) -> Option<(usize, usize, Vec<f64>)> {
        match self {
            Node::Matrix {
                rows, cols, data, ..
            } => Some((*rows, *cols, data.clone())),
            Node::Seq { items, .. } => {
                let data: Option<Vec<f64>> = items.iter().map(|n| n.as_f64()).collect();
                data.map(|d| (1, d.len(), d))
            }
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct YamlError {
    pub line: usize,
    pub message: String,
}

impl fmt::Display for YamlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

impl std::error::Error for YamlError {}

fn err(line: usize, message: impl Into<String>) -> YamlError {
    YamlError {
        line,
        message: message.into(),
    }
}

fn parse_number(text: &str) -> Option<f64> {
    let t = text.trim();
    match t {
        ".nan" | ".NaN" | ".NAN" => Some(f64::NAN),
        ".inf" | ".Inf" | "+.inf" => Some(f64::INFINITY),
        "-.inf" | "-.Inf" => Some(f64::NEG_INFINITY),
        _ => {
            // OpenCV writes "1." and "-3.5e-01"; Rust's parser takes both.
            t.parse::<f64>().ok()
        }
    }
}

#[derive(Debug)]
struct Line {
    no: usize,
    indent: usize,
    text: String,
}

/// Removes a trailing `# comment` that is not inside quotes.
fn strip_comment(s: &str) -> &str {
    let mut in_single = false;
    let mut in_double = false;
    for (i, c) in s.char_indices() {
        match c {
            '\'' if !in_double => in_single = !in_single,
            '"' if !in_single => in_double = !in_double,
            '#' if !in_single && !in_double && (i == 0 || s[..i].ends_with([' ', '\t'])) => {
                return &s[..i];
            }
            _ => {}
        }
    }
    s
}

fn bracket_balance(s: &str) -> i64 {
    let mut depth = 0i64;
    let mut in_quote: Option<char> = None;
    for c in s.chars() {
        match (in_quote, c) {
            (Some(q), c) if c == q => in_quote = None,
            (Some(_), _) => {}
            (None, '"') | (None, '\'') => in_quote = Some(c),
            (None, '[') | (None, '{') => depth += 1,
            (None, ']') | (None, '}') => depth -= 1,
            _ => {}
        }
    }
    depth
}

fn logical_lines(text: &str) -> Result<Vec<Line>, YamlError> {
    let mut out: Vec<Line> = Vec::new();
    let mut pending: Option<(Line, i64)> = None;
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let raw = raw.trim_end_matches('\r');
        if raw.contains('\t') && raw.trim_start().len() != raw.len() && raw.starts_with('\t') {
            return Err(err(no, "tab used for indentation (YAML requires spaces)"));
        }
        let stripped = strip_comment(raw);
        if let Some((mut line, depth)) = pending.take() {
            line.text.push(' ');
            line.text.push_str(stripped.trim());
            let depth = depth + bracket_balance(stripped);
            if depth > 0 {
                pending = Some((line, depth));
            } else if depth < 0 {
                return Err(err(no, "unbalanced ']' or '}'"));
            } else {
                out.push(line);
            }
            continue;
        }
        let trimmed = stripped.trim();
        if trimmed.is_empty() {
            continue;
        }
        if no == 1 || out.is_empty() {
            if trimmed.starts_with("%YAML") {
                continue;
            }
            if trimmed == "---" {
                continue;
            }
        }
        if trimmed == "---" || trimmed == "..." {
            continue;
        }
        let indent = stripped.len() - stripped.trim_start().len();
        let depth = bracket_balance(trimmed);
        let line = Line {
            no,
            indent,
            text: trimmed.to_string(),
        };
        if depth > 0 {
            pending = Some((line, depth));
        } else if depth < 0 {
            return Err(err(no, "unbalanced ']' or '}'"));
        } else {
            out.push(line);
        }
    }
    if let Some((line, _)) = pending {
        return Err(err(
            line.no,
            "unterminated '[' (flow sequence never closed)",
        ));
    }
    Ok(out)
}

/// Parses an OpenCV FileStorage YAML document into its top-level mapping.
pub fn parse(text: &str) -> Result<Node, YamlError> {
    let lines = logical_lines(text)?;
    if lines.is_empty() {
        return Ok(Node::Map {
            entries: Vec::new(),
            line: 1,
        });
    }
    let mut pos = 0;
    let indent = lines[0].indent;
    let node = parse_block(&lines, &mut pos, indent)?;
    if pos < lines.len() {
        return Err(err(
            lines[pos].no,
            format!("unexpected indentation ({} spaces)", lines[pos].indent),
        ));
    }
    Ok(node)
}

fn parse_block(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, YamlError> {
    let first = &lines[*pos];
    if first.text == "-" || first.text.starts_with("- ") {
        parse_seq(lines, pos, indent)
    } else {
        parse_map(lines, pos, indent)
    }
}

fn parse_seq(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, YamlError> {
    let line_no = lines[*pos].no;
    let mut items = Vec::new();
    while *pos < lines.len() && lines[*pos].indent == indent {
        let l = &lines[*pos];
        if !(l.text == "-" || l.text.starts_with("- ")) {
            break;
        }
        let rest = l.text[1..].trim();
        *pos += 1;
        if rest.is_empty() {
            if *pos < lines.len() && lines[*pos].indent > indent {
                let child_indent = lines[*pos].indent;
                items.push(parse_block(lines, pos, child_indent)?);
            } else {
                items.push(Node::Scalar {
                    text: String::new(),
                    line: l.no,
                });
            }
        } else {
            items.push(parse_inline(rest, l.no)?);
        }
    }
    Ok(Node::Seq {
        items,
        line: line_no,
    })
}

fn split_key(text: &str, line: usize) -> Result<(String, &str), YamlError> {
    // Keys may be quoted.
    let (key, rest) = if let Some(q) = text.chars().next().filter(|c| *c == '"' || *c == '\'') {
        let end = text[1..]
            .find(q)
            .ok_or_else(|| err(line, "unterminated quoted key"))?;
        let key = text[1..1 + end].to_string();
        let rest = text[2 + end..].trim_start();
        let rest = rest
            .strip_prefix(':')
            .ok_or_else(|| err(line, format!("expected ':' after key \"{key}\"")))?;
        (key, rest)
    } else {
        let colon = text
            .find(": ")
            .or_else(|| text.ends_with(':').then(|| text.len() - 1))
            .ok_or_else(|| err(line, format!("expected 'key: value', found \"{text}\"")))?;
        (text[..colon].trim().to_string(), &text[colon + 1..])
    };
    if key.is_empty() {
        return Err(err(line, "empty key"));
    }
    Ok((key, rest.trim()))
}

fn parse_map(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, YamlError> {
    let line_no = lines[*pos].no;
    let mut entries: Vec<(String, Node)> = Vec::new();
    while *pos < lines.len() && lines[*pos].indent == indent {
        let l = &lines[*pos];
        if l.text.starts_with("- ") || l.text == "-" {
            return Err(err(l.no, "sequence item where a 'key: value' was expected"));
        }
        let (key, rest) = split_key(&l.text, l.no)?;
        *pos += 1;
        let (tag, rest) = if let Some(stripped) = rest.strip_prefix("!!") {
            let end = stripped.find(' ').unwrap_or(stripped.len());
            (Some(&stripped[..end]), stripped[end..].trim())
        } else {
            (None, rest)
        };
        let value = if rest.is_empty() {
            if *pos < lines.len() && lines[*pos].indent > indent {
                let child_indent = lines[*pos].indent;
                parse_block(lines, pos, child_indent)?
            } else if *pos < lines.len()
                && lines[*pos].indent == indent
                && lines[*pos].text.starts_with("- ")
            {
                // YAML allows a block sequence at the key's own indentation.
                parse_seq(lines, pos, indent)?
            } else {
                Node::Scalar {
                    text: String::new(),
                    line: l.no,
                }
            }
        } else {
            parse_inline(rest, l.no)?
        };
        let value = match tag {
            Some("opencv-matrix") => matrix_from_map(&key, value, l.no)?,
            _ => value,
        };
        if entries.iter().any(|(k, _)| *k == key) {
            return Err(err(l.no, format!("duplicate key \"{key}\"")));
        }
        entries.push((key, value));
    }
    Ok(Node::Map {
        entries,
        line: line_no,
    })
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    if s.len() >= 2
        && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')))
    {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

fn parse_inline(text: &str, line: usize) -> Result<Node, YamlError> {
    let t = text.trim();
    if let Some(inner) = t.strip_prefix('[') {
        let inner = inner
            .strip_suffix(']')
            .ok_or_else(|| err(line, "flow sequence does not end with ']'"))?;
        let mut items = Vec::new();
        let mut depth = 0;
        let mut start = 0;
        let mut in_quote: Option<char> = None;
        let bytes: Vec<char> = inner.chars().collect();
        let mut parts = Vec::new();
        for (i, c) in bytes.iter().enumerate() {
            match (in_quote, *c) {
                (Some(q), c) if c == q => in_quote = None,
                (Some(_), _) => {}
                (None, '"') | (None, '\'') => in_quote = Some(*c),
                (None, '[') => depth += 1,
                (None, ']') => depth -= 1,
                (None, ',') if depth == 0 => {
                    parts.push(bytes[start..i].iter().collect::<String>());
                    start = i + 1;
                }
                _ => {}
            }
        }
        let last: String = bytes[start..].iter().collect();
        if !last.trim().is_empty() {
            parts.push(last);
        }
        for p in parts {
            if p.trim().is_empty() {
                return Err(err(line, "empty item in flow sequence"));
            }
            items.push(parse_inline(&p, line)?);
        }
        return Ok(Node::Seq { items, line });
    }
    if t.starts_with('{') {
        return Err(err(line, "flow mappings ('{ ... }') are not supported"));
    }
    Ok(Node::Scalar {
        text: unquote(t),
        line,
    })
}

fn matrix_from_map(key: &str, node: Node, line: usize) -> Result<Node, YamlError> {
    let field = |name: &str| {
        node.get(name)
            .ok_or_else(|| err(line, format!("opencv-matrix \"{key}\" has no '{name}'")))
    };
    let rows = field("rows")?
        .as_f64()
        .filter(|v| *v >= 0.0 && v.fract() == 0.0)
        .ok_or_else(|| {
            err(
                line,
                format!("opencv-matrix \"{key}\": 'rows' is not a whole number"),
            )
        })? as usize;
    let cols = field("cols")?
        .as_f64()
        .filter(|v| *v >= 0.0 && v.fract() == 0.0)
        .ok_or_else(|| {
            err(
                line,
                format!("opencv-matrix \"{key}\": 'cols' is not a whole number"),
            )
        })? as usize;
    let dt = field("dt")?.as_str().unwrap_or("");
    if !matches!(dt, "d" | "f" | "i" | "u" | "s" | "w" | "c") {
        return Err(err(
            line,
            format!("opencv-matrix \"{key}\": unsupported dt '{dt}'"),
        ));
    }
    let data_node = field("data")?;
    let data = match data_node {
        Node::Seq { items, .. } => items
            .iter()
            .map(|n| {
                n.as_f64().ok_or_else(|| {
                    err(
                        n.line(),
                        format!("opencv-matrix \"{key}\": non-numeric data item"),
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?,
        other => {
            return Err(err(
                other.line(),
                format!("opencv-matrix \"{key}\": 'data' is not a sequence"),
            ));
        }
    };
    if rows.checked_mul(cols) != Some(data.len()) {
        return Err(err(
            line,
            format!(
                "opencv-matrix \"{key}\": {rows}x{cols} needs {} values, found {}",
                rows.saturating_mul(cols),
                data.len()
            ),
        ));
    }
    Ok(Node::Matrix {
        rows,
        cols,
        data,
        line,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "%YAML:1.0\n---\nnames:\n   - \"1\"\n   - \"2\"\nK_1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1.0e+03, 0., 3.2e+02, 0.,\n       1.0e+03, 2.4e+02, 0., 0., 1. ]\ncount: 2\n";

    #[test]
    fn parses_opencv_sample() {
        let root = parse(SAMPLE).unwrap();
        let names = root.get("names").unwrap();
        match names {
            Node::Seq { items, .. } => {
                assert_eq!(items.len(), 2);
                assert_eq!(items[1].as_str(), Some("2"));
            }
            _ => panic!("names is not a sequence"),
        }
        let (r, c, d) = root.get("K_1").unwrap().as_matrix().unwrap();
        assert_eq!((r, c), (3, 3));
        assert_eq!(d[2], 320.0);
        assert_eq!(root.get("count").unwrap().as_f64(), Some(2.0));
    }

    #[test]
    fn reports_line_of_bad_matrix() {
        let bad = SAMPLE.replace("rows: 3", "rows: 4");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.line, 6);
        assert!(e.message.contains("4x3 needs 12"), "{e}");
    }

    #[test]
    fn unterminated_flow_is_an_error() {
        let e = parse("a: [1, 2,\n").unwrap_err();
        assert_eq!(e.line, 1);
    }
}
