//! A cheap pre-check of XML text before `roxmltree` parses it: the element nesting depth and
//! the number of attributes per element.
//!
//! `roxmltree` and the MJCF converter walk the element tree; a document nested thousands of
//! levels deep (a crafted or corrupted file) would otherwise exhaust the stack. Real MJCF and
//! OpenSim files nest fewer than 50 levels, so anything deeper than [`MAX_DEPTH`] is refused
//! before parsing. `roxmltree` also compares each attribute with the element's earlier ones
//! (quadratic: 100 000 attributes on one tag take minutes), so a start tag with more than
//! [`MAX_ATTRIBUTES`] is refused too; real elements carry fewer than 30. The scan is one linear pass over the bytes, without recursion; it knows
//! comments, CDATA sections, processing instructions, `<!DOCTYPE …>` (with an internal subset),
//! self-closing tags and quoted attribute values (which may hold `>` or `/`). It checks nesting
//! only: well-formedness is left to the parser.

/// The deepest element nesting accepted in an XML model, marker set or IK setup file.
pub const MAX_DEPTH: usize = 256;

/// The most attributes accepted on one element.
pub const MAX_ATTRIBUTES: usize = 1024;

/// A document goes past one of the limits. Its message leaves the line out: the readers put
/// it after the file name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TooBig {
    /// Elements nested deeper than the limit.
    #[error(
        "elements nested more than {limit} levels deep, the limit of this reader (real MJCF and OpenSim files nest \
         fewer than 50)"
    )]
    Depth {
        /// 1-based line of the start tag that went past the limit.
        line: u32,
        /// The limit.
        limit: usize,
    },
    /// A `<!ENTITY …>` declaration in the document type.
    #[error("an <!ENTITY> declaration: entities are not supported by this reader (MJCF and OpenSim files use none)")]
    Entity {
        /// 1-based line of the declaration.
        line: u32,
    },
    /// A start tag with more attributes than the limit.
    #[error(
        "an element with more than {limit} attributes, the limit of this reader (real elements carry fewer than 30)"
    )]
    Attributes {
        /// 1-based line of the start tag.
        line: u32,
        /// The limit.
        limit: usize,
    },
}

impl TooBig {
    /// 1-based line of the offending start tag.
    pub fn line(&self) -> u32 {
        match self {
            TooBig::Depth { line, .. } | TooBig::Attributes { line, .. } | TooBig::Entity { line } => *line,
        }
    }
}

/// Check that no element of `text` is nested more than `limit` levels deep or carries more
/// than [`MAX_ATTRIBUTES`] attributes.
pub fn check_depth(text: &str, limit: usize) -> Result<(), TooBig> {
    let b = text.as_bytes();
    let mut line: u32 = 1;
    let mut depth = 0usize;
    let mut i = 0;
    // Advance to just past `end`, counting lines; an unterminated construct ends the scan.
    let skip_past = |i: &mut usize, line: &mut u32, end: &[u8]| {
        while *i < b.len() {
            if b[*i..].starts_with(end) {
                *i += end.len();
                return;
            }
            if b[*i] == b'\n' {
                *line += 1;
            }
            *i += 1;
        }
    };
    while i < b.len() {
        match b[i] {
            b'\n' => {
                line += 1;
                i += 1;
            }
            b'<' => {
                let rest = &b[i..];
                if rest.starts_with(b"<!--") {
                    i += 4;
                    skip_past(&mut i, &mut line, b"-->");
                } else if rest.starts_with(b"<![CDATA[") {
                    i += 9;
                    skip_past(&mut i, &mut line, b"]]>");
                } else if rest.starts_with(b"<?") {
                    i += 2;
                    skip_past(&mut i, &mut line, b"?>");
                } else if rest.starts_with(b"<!") {
                    // DOCTYPE and friends: up to the `>` outside brackets, quotes, comments and
                    // processing instructions. An entity declaration is refused: its value is
                    // markup the parser expands where it is referenced, out of this scan's
                    // sight (an entity of 10 000 nested tags), and MJCF and OpenSim files
                    // declare none.
                    i += 2;
                    let (mut brackets, mut quote) = (0usize, None::<u8>);
                    while i < b.len() {
                        if quote.is_none() {
                            if b[i..].starts_with(b"<!--") {
                                i += 4;
                                skip_past(&mut i, &mut line, b"-->");
                                continue;
                            }
                            if b[i..].starts_with(b"<?") {
                                i += 2;
                                skip_past(&mut i, &mut line, b"?>");
                                continue;
                            }
                            if b[i..].starts_with(b"<!ENTITY") {
                                return Err(TooBig::Entity { line });
                            }
                        }
                        let c = b[i];
                        i += 1;
                        match (quote, c) {
                            (_, b'\n') => line += 1,
                            (Some(q), c) if c == q => quote = None,
                            (Some(_), _) => {}
                            (None, b'"' | b'\'') => quote = Some(c),
                            (None, b'[') => brackets += 1,
                            (None, b']') => brackets = brackets.saturating_sub(1),
                            (None, b'>') if brackets == 0 => break,
                            _ => {}
                        }
                    }
                } else if rest.starts_with(b"</") {
                    depth = depth.saturating_sub(1);
                    i += 2;
                    skip_past(&mut i, &mut line, b">");
                } else {
                    let start_line = line;
                    i += 1;
                    let mut quote = None::<u8>;
                    let mut self_closing = false;
                    let mut attributes = 0usize;
                    while i < b.len() {
                        let c = b[i];
                        i += 1;
                        match (quote, c) {
                            (_, b'\n') => line += 1,
                            (Some(q), c) if c == q => quote = None,
                            (Some(_), _) => {}
                            (None, b'"' | b'\'') => quote = Some(c),
                            (None, b'=') => {
                                attributes += 1;
                                if attributes > MAX_ATTRIBUTES {
                                    return Err(TooBig::Attributes { line: start_line, limit: MAX_ATTRIBUTES });
                                }
                            }
                            (None, b'>') => {
                                self_closing = i >= 2 && b[i - 2] == b'/';
                                break;
                            }
                            _ => {}
                        }
                    }
                    if !self_closing {
                        depth += 1;
                        if depth > limit {
                            return Err(TooBig::Depth { line: start_line, limit });
                        }
                    }
                }
            }
            _ => i += 1,
        }
    }
    Ok(())
}

/// 1-based line numbers of byte offsets by binary search over the line starts:
/// `roxmltree::Document::text_pos_at` rescans the text from its start on every call, which
/// made naming the line of each of n elements O(n²).
#[derive(Debug, Clone)]
pub struct LineIndex {
    newlines: Vec<usize>,
}

impl LineIndex {
    /// Index the line breaks of `text`.
    pub fn new(text: &str) -> Self {
        LineIndex { newlines: text.bytes().enumerate().filter(|(_, b)| *b == b'\n').map(|(i, _)| i).collect() }
    }

    /// The 1-based line holding byte offset `pos`.
    pub fn line(&self, pos: usize) -> u32 {
        u32::try_from(self.newlines.partition_point(|&n| n < pos) + 1).unwrap_or(u32::MAX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_elements_and_nothing_else() {
        let ok = "<?xml version=\"1.0\"?>\n<!DOCTYPE a [<!-- ' --><?pi ' ?><!ELEMENT a ANY>]>\n<a k=\"x>y/\" j='</a>'>\
                  <!-- <b><b><b> --><![CDATA[<b><b><b>]]><?pi <b><b> ?><c/><c /><d></d></a>";
        assert_eq!(check_depth(ok, 2), Ok(()));
        // A quote in a DTD comment does not hide the elements after it; entities are refused.
        assert!(check_depth("<!DOCTYPE a [<!-- ' -->]><a><a><a></a></a></a>", 2).is_err());
        let entity = "<!DOCTYPE a [\n<!ENTITY e \"<a><a><a>\">]><a>&e;</a>";
        assert_eq!(check_depth(entity, 2), Err(TooBig::Entity { line: 2 }));
        assert_eq!(check_depth("<a><b><c></c></b></a>", 2), Err(TooBig::Depth { line: 1, limit: 2 }));
        assert_eq!(check_depth("<a>\n<b>\n<c/></b></a>", 2), Ok(()));
        assert_eq!(check_depth("<a>\n<b\n x='1'>\n<c></c></b></a>", 2), Err(TooBig::Depth { line: 4, limit: 2 }));
        // Siblings do not add up.
        assert_eq!(check_depth(&"<a></a>".repeat(10_000), 1), Ok(()));
        let wide = |n: usize| format!("<a{}/>", (0..n).map(|i| format!(" k{i}='=='")).collect::<String>());
        assert_eq!(check_depth(&wide(MAX_ATTRIBUTES), 1), Ok(()));
        assert_eq!(
            check_depth(&wide(MAX_ATTRIBUTES + 1), 1),
            Err(TooBig::Attributes { line: 1, limit: MAX_ATTRIBUTES })
        );
        let lines = LineIndex::new("a\nbc\n\nd");
        assert_eq!([0, 1, 2, 4, 5, 6, 7].map(|p| lines.line(p)), [1, 1, 2, 2, 3, 4, 4]);
        let deep = "<a>".repeat(100_000);
        assert_eq!(check_depth(&deep, MAX_DEPTH), Err(TooBig::Depth { line: 1, limit: MAX_DEPTH }));
    }
}
