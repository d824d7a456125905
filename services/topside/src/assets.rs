//! The dashboard (`web/`), built into the binary: it works with no internet and no files
//! beside the binary.

const INDEX: &str = include_str!("../../../web/index.html");
const APP: &str = include_str!("../../../web/app.js");
const STYLE: &str = include_str!("../../../web/style.css");

/// A file of the dashboard and its content type.
pub fn get(name: &str) -> Option<(&'static str, &'static str)> {
    match name {
        "index.html" => Some((INDEX, "text/html; charset=utf-8")),
        "app.js" => Some((APP, "text/javascript; charset=utf-8")),
        "style.css" => Some((STYLE, "text/css; charset=utf-8")),
        _ => None,
    }
}
