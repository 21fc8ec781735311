//! The report page itself: one self-contained HTML5 file (inline CSS, no scripts, pictures by relative
//! name). All text from the input goes through [`escape`].

use std::fmt::Write;

use super::{
    ImageError, MeshRow, ReportInput, DIFFERENCE_FILE, HEATMAP_FILE, ORIGINAL_FILE, REDUCED_FILE, SHADOW_MASK_FILE,
};

/// `s` with the characters that are special in HTML text and attribute values (`& < > " '`) replaced by
/// character references.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// An integer with thin-space thousands separators (`1 234 567`).
fn int(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() * 2);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push('\u{2009}');
        }
        out.push(c);
    }
    out
}

/// A real with about four significant digits, in scientific notation when very large or small.
fn real(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if !x.is_finite() {
        x.to_string()
    } else if (1e-3..1e6).contains(&x.abs()) {
        let decimals = (3 - x.abs().log10().floor() as i32).max(0) as usize;
        format!("{x:.decimals$}")
    } else {
        format!("{x:.3e}")
    }
}

fn percent(x: f64) -> String {
    if x.is_finite() {
        format!("{:.2}\u{a0}%", 100.0 * x)
    } else {
        "–".into()
    }
}

/// `after / before` as a percentage, or a dash when nothing was there.
fn kept(before: u64, after: u64) -> String {
    if before == 0 {
        "–".into()
    } else {
        percent(after as f64 / before as f64)
    }
}

const STYLE: &str = "\
body { font-family: system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif; margin: 2em auto; max-width: 1600px;
       padding: 0 1.5em; color: #222; background: #fafafa; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; }
.grid { display: flex; flex-wrap: wrap; gap: 1.5em; }
figure { margin: 0; flex: 1 1 420px; max-width: 800px; }
figure img { width: 100%; height: auto; display: block; border: 1px solid #bbb; background: #000; }
figcaption { font-size: 0.9em; margin-top: 0.4em; color: #444; }
figcaption b { color: #222; }
table { border-collapse: collapse; font-size: 0.9em; }
th, td { padding: 0.25em 0.7em; border-bottom: 1px solid #ddd; text-align: right; white-space: nowrap; }
th { background: #eee; position: sticky; top: 0; }
td.name, th.name, td.text { text-align: left; white-space: normal; word-break: break-all; }
tr.total td { font-weight: bold; border-top: 2px solid #999; }
table.kv th { text-align: left; background: none; position: static; font-weight: normal; color: #555; }
table.kv td { text-align: left; }
.metrics { display: flex; flex-wrap: wrap; gap: 1em; }
.metric { background: #fff; border: 1px solid #ccc; border-radius: 6px; padding: 0.6em 1em; min-width: 10em; }
.metric .v { font-size: 1.5em; font-weight: bold; }
.metric .k { font-size: 0.85em; color: #555; }
.note { font-size: 0.85em; color: #555; }
";

fn figure(page: &mut String, file: &str, title: &str, legend: &str) {
    let _ = writeln!(
        page,
        "<figure><img src=\"{}\" alt=\"{}\"><figcaption><b>{}</b> — {}</figcaption></figure>",
        escape(file),
        escape(title),
        escape(title),
        escape(legend)
    );
}

fn metric(page: &mut String, value: &str, key: &str) {
    let _ = writeln!(
        page,
        "<div class=\"metric\"><div class=\"v\">{}</div><div class=\"k\">{}</div></div>",
        escape(value),
        escape(key)
    );
}

fn mesh_row(page: &mut String, m: &MeshRow, class: &str) {
    let _ = writeln!(
        page,
        "<tr{class}><td class=\"name\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>\
         <td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"text\">{}</td></tr>",
        escape(&m.name),
        int(m.vertices_before),
        int(m.vertices_after),
        kept(m.vertices_before, m.vertices_after),
        int(m.triangles_before),
        int(m.triangles_after),
        percent(m.budget_share),
        real(m.view),
        real(m.irradiance),
        real(m.silhouette),
        real(m.shadow),
        escape(&m.status),
    );
}

/// The page for `input`, whose renders differ by `error`; `heatmap` and `mask` say whether those pictures
/// were written.
pub(super) fn page(input: &ReportInput, error: &ImageError, heatmap: bool, mask: bool) -> String {
    let title = escape(&input.title);
    let mut p = String::with_capacity(8192 + 512 * input.meshes.len());
    let _ = write!(
        p,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <meta name=\"generator\" content=\"meshlight {}\">\n<title>{title}</title>\n<style>\n{STYLE}</style>\n\
         </head>\n<body>\n<h1>{title}</h1>\n",
        env!("CARGO_PKG_VERSION")
    );

    p.push_str("<h2>Image error</h2>\n<div class=\"metrics\">\n");
    metric(&mut p, &format!("{:.4}", error.flip_mean), "mean ꟻLIP");
    metric(&mut p, &format!("{:.4}", error.flip_max), "max ꟻLIP");
    metric(&mut p, &format!("{:.4}", error.rmse), "RMSE (display)");
    metric(&mut p, &real(error.rmse_linear), "RMSE (linear radiance)");
    p.push_str(
        "</div>\n<p class=\"note\">Reduced render against the original. ꟻLIP (Andersson et al. 2020, LDR, \
         67 pixels per degree) and RMSE on the tone-mapped sRGB values in [0, 1]; 0 is identical.</p>\n",
    );

    p.push_str("<h2>Renders</h2>\n<div class=\"grid\">\n");
    figure(
        &mut p,
        ORIGINAL_FILE,
        "Original",
        "the scene before reduction, from the scene camera",
    );
    figure(
        &mut p,
        REDUCED_FILE,
        "Reduced",
        "the reduced scene, same camera, samples and seed",
    );
    p.push_str("</div>\n<div class=\"grid\" style=\"margin-top:1.5em\">\n");
    figure(
        &mut p,
        DIFFERENCE_FILE,
        "Difference",
        "per-pixel ꟻLIP error, magma colour map: black no visible difference, yellow-white the largest",
    );
    if heatmap {
        figure(
            &mut p,
            HEATMAP_FILE,
            "Importance",
            "importance density of the proxy, logarithmic: red high, blue low, dark blue none",
        );
    }
    if mask {
        figure(
            &mut p,
            SHADOW_MASK_FILE,
            "Shadow mask",
            "white: silhouette importance recorded, red: suppressed by outshining, blue: shadow without silhouette",
        );
    }
    p.push_str("</div>\n");

    if !input.summary.is_empty() {
        p.push_str("<h2>Summary</h2>\n<table class=\"kv\">\n");
        for (k, v) in &input.summary {
            let _ = writeln!(p, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v));
        }
        p.push_str("</table>\n");
    }

    let _ = writeln!(p, "<h2>Meshes ({})</h2>", int(input.meshes.len() as u64));
    p.push_str(
        "<table class=\"meshes\">\n<tr><th class=\"name\">mesh</th><th>vertices before</th><th>after</th>\
         <th>kept</th><th>triangles before</th><th>after</th><th>budget share</th><th>view</th>\
         <th>irradiance</th><th>silhouette</th><th>shadow</th><th class=\"name\">status</th></tr>\n",
    );
    for m in &input.meshes {
        mesh_row(&mut p, m, "");
    }
    if input.meshes.len() > 1 {
        let mut total = MeshRow {
            name: "total".into(),
            ..MeshRow::default()
        };
        for m in &input.meshes {
            total.vertices_before = total.vertices_before.saturating_add(m.vertices_before);
            total.vertices_after = total.vertices_after.saturating_add(m.vertices_after);
            total.triangles_before = total.triangles_before.saturating_add(m.triangles_before);
            total.triangles_after = total.triangles_after.saturating_add(m.triangles_after);
            total.budget_share += m.budget_share;
            total.view += m.view;
            total.irradiance += m.irradiance;
            total.silhouette += m.silhouette;
            total.shadow += m.shadow;
        }
        mesh_row(&mut p, &total, " class=\"total\"");
    }
    p.push_str(
        "</table>\n<p class=\"note\">Budget share: the mesh's fraction of the scene's vertex target. \
         View, irradiance, silhouette, shadow: the mesh's importance sums.</p>\n</body>\n</html>\n",
    );
    p
}
