//! XML text → owned element tree with `<include>` spliced in, so later stages see one
//! document while every element still remembers the file and line it came from.

use super::MjcfError;
use std::sync::Arc;

/// One XML element, detached from the `roxmltree` document it was parsed from.
#[derive(Debug, Clone)]
pub struct Elem {
    /// Tag name.
    pub tag: String,
    /// Attributes in document order.
    pub attrs: Vec<(String, String)>,
    /// Child elements (text and comments dropped; MJCF carries no text content).
    pub children: Vec<Elem>,
    /// 1-based line of the start tag.
    pub line: u32,
    /// The file it came from (`None` for the top-level string).
    pub file: Option<Arc<str>>,
}

impl Elem {
    /// The attribute's value, if present.
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attrs.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }
}

/// Fetches the text of an included file by path; `Err` carries a human-readable reason.
/// Paths are tried as MuJoCo (4.0.1, checked) does: first relative to the top-level model's
/// directory, then relative to the including file's directory.
pub type Resolver<'a> = dyn FnMut(&str) -> Result<String, String> + 'a;

/// Includes nested deeper than this are taken to be a cycle.
const MAX_INCLUDE_DEPTH: usize = 32;

pub(crate) fn parse_document(
    text: &str,
    file: Option<Arc<str>>,
    main_dir: &str,
    resolver: &mut Option<&mut Resolver<'_>>,
    depth: usize,
) -> Result<Elem, MjcfError> {
    let doc = roxmltree::Document::parse(text).map_err(|e| MjcfError {
        path: String::new(),
        line: e.pos().row,
        file: file.as_deref().map(str::to_owned),
        message: format!("XML syntax error: {e}"),
    })?;
    let ctx = Ctx { doc: &doc, file: &file, main_dir };
    convert(&ctx, doc.root_element(), resolver, depth, "")
}

/// What every element of one document shares while it is converted.
struct Ctx<'a, 'i> {
    doc: &'a roxmltree::Document<'i>,
    file: &'a Option<Arc<str>>,
    main_dir: &'a str,
}

pub(crate) fn dir_of(file: Option<&str>) -> &str {
    match file {
        Some(f) => f.rfind(['/', '\\']).map_or("", |i| &f[..=i]),
        None => "",
    }
}

fn convert(
    ctx: &Ctx<'_, '_>,
    node: roxmltree::Node<'_, '_>,
    resolver: &mut Option<&mut Resolver<'_>>,
    depth: usize,
    parent_path: &str,
) -> Result<Elem, MjcfError> {
    let (doc, file) = (ctx.doc, ctx.file);
    let tag = node.tag_name().name().to_owned();
    let attrs: Vec<(String, String)> = node.attributes().map(|a| (a.name().to_owned(), a.value().to_owned())).collect();
    let line = doc.text_pos_at(node.range().start).row;
    let mut elem = Elem { tag, attrs, children: Vec::new(), line, file: file.clone() };
    let path = super::join_path(parent_path, &elem);
    for child in node.children().filter(|n| n.is_element()) {
        if child.tag_name().name() == "include" {
            let inc = convert(ctx, child, &mut None, depth, &path)?;
            let err = |msg: String| MjcfError::at(&inc, &super::join_path(&path, &inc), msg);
            let name = inc.attr("file").ok_or_else(|| err("missing attribute \"file\"".into()))?;
            let Some(res) = resolver.as_deref_mut() else {
                return Err(err(format!(
                    "cannot include \"{name}\": the model was loaded from a string without an include resolver"
                )));
            };
            if depth >= MAX_INCLUDE_DEPTH {
                return Err(err(format!("include nesting deeper than {MAX_INCLUDE_DEPTH} (cycle?)")));
            }
            let candidates: Vec<String> = if name.starts_with('/') || name.contains(":\\") {
                vec![name.to_owned()]
            } else {
                let mut c = vec![format!("{}{name}", ctx.main_dir)];
                let local = format!("{}{name}", dir_of(file.as_deref()));
                if local != c[0] {
                    c.push(local);
                }
                c
            };
            let mut found = None;
            let mut reasons = Vec::new();
            for c in &candidates {
                match res(c) {
                    Ok(text) => {
                        found = Some((c, text));
                        break;
                    }
                    Err(e) => reasons.push(format!("\"{c}\": {e}")),
                }
            }
            let Some((joined, text)) = found else {
                return Err(err(format!("cannot read included file {}", reasons.join("; "))));
            };
            let sub = parse_document(&text, Some(Arc::from(joined.as_str())), ctx.main_dir, resolver, depth + 1)?;
            if sub.tag != "mujoco" && sub.tag != "mujocoinclude" {
                return Err(MjcfError::at(
                    &sub,
                    &sub.tag,
                    "the root element of an included file must be <mujoco> or <mujocoinclude>".into(),
                ));
            }
            elem.children.extend(sub.children);
        } else {
            let c = convert(ctx, child, resolver, depth, &path)?;
            elem.children.push(c);
        }
    }
    Ok(elem)
}
