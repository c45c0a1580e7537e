//! XML text → owned element tree with `<include>` spliced in, so later stages see one
//! document while every element still remembers the file and line it came from.

use super::MjcfError;
use std::sync::Arc;

/// One XML element, detached from the `roxmltree` document it was parsed from.
///
/// Dropping it is iterative (see the `Drop` impl), so even a tree deeper than the depth
/// limit could not overflow the stack on the way out.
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

impl std::fmt::Debug for Elem {
    /// Shallow on purpose: a derived `Debug` would recurse through the whole subtree.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Elem")
            .field("tag", &self.tag)
            .field("line", &self.line)
            .field("children", &self.children.len())
            .finish()
    }
}

impl Drop for Elem {
    fn drop(&mut self) {
        let mut pending = std::mem::take(&mut self.children);
        while let Some(mut e) = pending.pop() {
            pending.append(&mut e.children);
        }
    }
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

/// The deepest element nesting of a model, counted across included files (whose elements
/// take the place of their `<include>`), as for a single file ([`crate::xml_guard::MAX_DEPTH`]).
const MAX_DEPTH: usize = crate::xml_guard::MAX_DEPTH;

pub(crate) fn parse_document(
    text: &str,
    file: Option<Arc<str>>,
    main_dir: &str,
    resolver: &mut Option<&mut Resolver<'_>>,
    depth: usize,
    base_depth: usize,
) -> Result<Elem, MjcfError> {
    // Before roxmltree sees it: a document nested thousands deep would overflow its stack.
    crate::xml_guard::check_depth(text, MAX_DEPTH).map_err(|e| MjcfError {
        path: String::new(),
        line: e.line(),
        file: file.as_deref().map(str::to_owned),
        message: e.to_string(),
    })?;
    let doc = roxmltree::Document::parse(text).map_err(|e| MjcfError {
        path: String::new(),
        line: e.pos().row,
        file: file.as_deref().map(str::to_owned),
        message: format!("XML syntax error: {e}"),
    })?;
    let lines = crate::xml_guard::LineIndex::new(text);
    let ctx = Ctx { lines: &lines, file: &file, main_dir };
    convert(&ctx, doc.root_element(), resolver, depth, base_depth)
}

/// What every element of one document shares while it is converted.
struct Ctx<'a> {
    lines: &'a crate::xml_guard::LineIndex,
    file: &'a Option<Arc<str>>,
    main_dir: &'a str,
}

pub(crate) fn dir_of(file: Option<&str>) -> &str {
    match file {
        Some(f) => f.rfind(['/', '\\']).map_or("", |i| &f[..=i]),
        None => "",
    }
}

/// The element `node` alone (no children), at `parent_path`.
fn shallow(ctx: &Ctx<'_>, node: roxmltree::Node<'_, '_>) -> Elem {
    let tag = node.tag_name().name().to_owned();
    let attrs: Vec<(String, String)> = node.attributes().map(|a| (a.name().to_owned(), a.value().to_owned())).collect();
    let line = ctx.lines.line(node.range().start);
    Elem { tag, attrs, children: Vec::new(), line, file: ctx.file.clone() }
}

/// One element being converted: its children are visited in order, then it joins its parent.
struct Open<'a, 'i> {
    elem: Elem,
    path: String,
    children: roxmltree::Children<'a, 'i>,
}

/// Converts the tree under `root` with an explicit stack (no recursion per level), splicing
/// includes in; `base_depth` is how deep the including element sits.
fn convert(
    ctx: &Ctx<'_>,
    root: roxmltree::Node<'_, '_>,
    resolver: &mut Option<&mut Resolver<'_>>,
    depth: usize,
    base_depth: usize,
) -> Result<Elem, MjcfError> {
    let file = ctx.file;
    let elem = shallow(ctx, root);
    let path = super::join_path("", &elem);
    let mut stack = vec![Open { elem, path, children: root.children() }];
    while let Some(top) = stack.last_mut() {
        let Some(child) = top.children.by_ref().find(|n| n.is_element()) else {
            if let Some(done) = stack.pop() {
                match stack.last_mut() {
                    Some(parent) => parent.elem.children.push(done.elem),
                    None => return Ok(done.elem),
                }
            }
            continue;
        };
        let path = top.path.clone();
        if child.tag_name().name() == "include" {
            let inc = shallow(ctx, child);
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
            let here = base_depth + stack.len();
            let mut sub =
                parse_document(&text, Some(Arc::from(joined.as_str())), ctx.main_dir, resolver, depth + 1, here)?;
            if sub.tag != "mujoco" && sub.tag != "mujocoinclude" {
                return Err(MjcfError::at(
                    &sub,
                    &sub.tag,
                    "the root element of an included file must be <mujoco> or <mujocoinclude>".into(),
                ));
            }
            let children = std::mem::take(&mut sub.children);
            if let Some(top) = stack.last_mut() {
                top.elem.children.extend(children);
            }
        } else {
            let elem = shallow(ctx, child);
            let child_path = super::join_path(&path, &elem);
            if base_depth + stack.len() >= MAX_DEPTH {
                return Err(MjcfError::at(
                    &elem,
                    &child_path,
                    format!(
                        "elements nested more than {MAX_DEPTH} levels deep (included files counted), the limit of this \
                         loader (real models nest fewer than 50)"
                    ),
                ));
            }
            stack.push(Open { elem, path: child_path, children: child.children() });
        }
    }
    // The loop returns when the root element closes; the stack is never empty before that.
    Err(MjcfError {
        path: String::new(),
        line: 0,
        file: file.as_deref().map(str::to_owned),
        message: "empty document".into(),
    })
}
