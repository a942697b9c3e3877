//! Contact sheets: the pictures of a family's members (or of any files)
//! side by side, in rows, each labelled with its γ.

use std::path::{Path, PathBuf};

use super::{font, Image, PreviewError};
use crate::pipeline::family::numbered;
use crate::vdb::{MetaValue, VdbFile};

/// Pixels between two panels.
pub const GAP: u32 = 8;
/// Colour between panels.
pub const GAP_COLOUR: [u8; 3] = [255, 255, 255];
/// Colour of the labels.
pub const LABEL_COLOUR: [u8; 3] = [0, 0, 0];
/// Font pixels per label pixel.
pub const LABEL_SCALE: u32 = 2;
/// Where a label's top left corner is in its caption.
pub const LABEL_AT: (u32, u32) = (6, 4);
/// Height of the caption above each panel of a sheet with labels.
pub const CAPTION: u32 = 7 * LABEL_SCALE + 8;

/// The files `args` name, in order: a file itself, or, for a name that is
/// no file, the numbered members of the family it names (`NAME_0001.vdb`,
/// `NAME_0002.vdb`, … up to the first one missing), as `medzone run` writes
/// them.
///
/// # Errors
/// [`PreviewError::Invalid`] for a name that is neither a file nor a
/// family's name.
pub fn expand(args: &[PathBuf]) -> Result<Vec<PathBuf>, PreviewError> {
    let mut out = Vec::new();
    for a in args {
        if a.exists() {
            out.push(a.clone());
            continue;
        }
        let members: Vec<PathBuf> = (1..).map(|i| numbered(a, i)).take_while(|p| p.exists()).collect();
        if members.is_empty() {
            return Err(PreviewError::Invalid(format!(
                "{}: no such file, nor a family of that name ({} does not exist)",
                a.display(),
                numbered(a, 1).display()
            )));
        }
        out.extend(members);
    }
    Ok(out)
}

/// A member's label, `gamma = 0.40`, from the `medzone_gamma` metadata of
/// its `mz` grid (of any grid without one); `None` when no grid has it.
pub fn label(file: &VdbFile) -> Option<String> {
    let gamma = |g: &crate::vdb::ReadGrid| {
        g.info.metadata.iter().find(|(k, _)| k == "medzone_gamma").and_then(|(_, v)| match v {
            MetaValue::Double(x) => Some(*x),
            MetaValue::Float(x) => Some(*x as f64),
            _ => None,
        })
    };
    let mz = file.grids.iter().find(|g| g.info.name == "mz").and_then(gamma);
    mz.or_else(|| file.grids.iter().find_map(gamma)).map(|g| format!("gamma = {g:.2}"))
}

/// The panel layout's column count: `columns`, or for `None` as many as
/// make the sheet about as wide as 16:9 allows for panels of `w × h`.
pub fn columns(n: usize, w: u32, h: u32, columns: Option<usize>) -> usize {
    if let Some(c) = columns {
        return c.clamp(1, n.max(1));
    }
    let aspect = 16.0 / 9.0 * h as f64 / w.max(1) as f64;
    ((n as f64 * aspect).sqrt().ceil() as usize).clamp(1, n.max(1))
}

/// The panels in rows of `columns`, [`GAP`] pixels apart, each below a
/// caption of [`CAPTION`] pixels with its label when any panel has one.
/// Panels may differ in size: each cell is as large as the largest.
///
/// # Errors
/// [`PreviewError::Invalid`] for no panels or a sheet over 2²⁸ pixels.
pub fn contact_sheet(panels: &[(Image, Option<String>)], columns: usize) -> Result<Image, PreviewError> {
    if panels.is_empty() {
        return Err(PreviewError::Invalid("a contact sheet needs at least one picture".into()));
    }
    let columns = columns.clamp(1, panels.len());
    let rows = panels.len().div_ceil(columns);
    let cw = panels.iter().map(|p| p.0.width).max().unwrap_or(0);
    let caption = caption_height(panels);
    let ch = panels.iter().map(|p| p.0.height).max().unwrap_or(0) + caption;
    let w = columns as u64 * cw as u64 + (columns as u64 - 1) * GAP as u64;
    let h = rows as u64 * ch as u64 + (rows as u64 - 1) * GAP as u64;
    if w * h > 1 << 28 {
        return Err(PreviewError::Invalid(format!("the contact sheet would be {w} × {h} pixels; use smaller pictures")));
    }
    let mut sheet = Image::filled(w as u32, h as u32, GAP_COLOUR);
    for (i, (img, text)) in panels.iter().enumerate() {
        let x = (i % columns) as u32 * (cw + GAP);
        let y = (i / columns) as u32 * (ch + GAP);
        if let Some(t) = text {
            // Drawn in the cell's own caption, so a long label is cut at its edge.
            let mut cap = Image::filled(cw, caption, GAP_COLOUR);
            font::draw(&mut cap, t, LABEL_AT.0, LABEL_AT.1, LABEL_SCALE, LABEL_COLOUR);
            sheet.paste(&cap, x, y);
        }
        sheet.paste(img, x, y + caption);
    }
    Ok(sheet)
}

/// The rows above each panel of a sheet of `panels`: [`CAPTION`] when
/// any has a label, else none.
pub fn caption_height(panels: &[(Image, Option<String>)]) -> u32 {
    if panels.iter().any(|p| p.1.is_some()) {
        CAPTION
    } else {
        0
    }
}

/// Where a label is drawn in its cell, `(x, y, width, height)`.
pub fn label_box(text: &str) -> (u32, u32, u32, u32) {
    (LABEL_AT.0, LABEL_AT.1, font::width(text, LABEL_SCALE), 7 * LABEL_SCALE)
}

/// Whether `path` looks like a PNG output name (for messages).
pub fn is_png(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"))
}
