//! The report's charts, drawn by the `plot` crate (its `chart` module: layout, SVG, and PNG
//! rendered from that SVG through resvg, antialiased, in the embedded DejaVu Sans Mono); this
//! module keeps the report's path to them and the XML checker of the report's tests.

pub use ::plot::chart::*;
pub use ::plot::svg::escape_xml;

/// A small XML well-formedness check for the tests of the SVG and HTML writers: one root
/// element, balanced and properly nested tags, quoted and unique attributes, only the predefined
/// or numeric entities, no raw `<` or `&` in text or values.
#[cfg(test)]
pub(crate) mod xml_check {
    /// The element names in document order, or what is wrong and where.
    pub(crate) fn well_formed(doc: &str) -> Result<Vec<String>, String> {
        let b = doc.as_bytes();
        let mut i = 0;
        let mut stack: Vec<String> = Vec::new();
        let mut names = Vec::new();
        let mut roots = 0;
        let err = |i: usize, what: &str| Err(format!("byte {i}: {what}"));
        while i < b.len() {
            if b[i] != b'<' {
                let end = doc[i..].find('<').map_or(b.len(), |k| i + k);
                let text = &doc[i..end];
                if stack.is_empty() && !text.trim().is_empty() {
                    return err(i, "text outside the root element");
                }
                entities(text).map_err(|e| format!("byte {i}: {e}"))?;
                i = end;
                continue;
            }
            let rest = &doc[i..];
            let close = |pat: &str| rest.find(pat).map(|k| i + k + pat.len());
            if rest.starts_with("<!--") {
                i = close("-->").ok_or(format!("byte {i}: unclosed comment"))?;
            } else if rest.starts_with("<!DOCTYPE") {
                if roots > 0 || !stack.is_empty() {
                    return err(i, "DOCTYPE after the root");
                }
                i = close(">").ok_or(format!("byte {i}: unclosed DOCTYPE"))?;
            } else if rest.starts_with("<?") {
                i = close("?>").ok_or(format!("byte {i}: unclosed processing instruction"))?;
            } else if let Some(tail) = rest.strip_prefix("</") {
                let end = tail.find('>').ok_or(format!("byte {i}: unclosed end tag"))?;
                let name = tail[..end].trim();
                match stack.pop() {
                    Some(open) if open == name => {}
                    other => return err(i, &format!("</{name}> closes {other:?}")),
                }
                i += 2 + end + 1;
            } else {
                i += 1;
                let name = name_at(doc, &mut i).ok_or(format!("byte {i}: bad element name"))?;
                if stack.is_empty() {
                    roots += 1;
                    if roots > 1 {
                        return err(i, "a second root element");
                    }
                }
                names.push(name.clone());
                let mut seen = Vec::new();
                loop {
                    while i < b.len() && b[i].is_ascii_whitespace() {
                        i += 1;
                    }
                    if doc[i..].starts_with("/>") {
                        i += 2;
                        break;
                    }
                    if doc[i..].starts_with('>') {
                        i += 1;
                        stack.push(name);
                        break;
                    }
                    let attr = name_at(doc, &mut i)
                        .ok_or(format!("byte {i}: bad attribute in <{name}>"))?;
                    if seen.contains(&attr) {
                        return err(i, &format!("duplicate attribute {attr} in <{name}>"));
                    }
                    seen.push(attr.clone());
                    if b.get(i) != Some(&b'=') {
                        return err(i, &format!("attribute {attr} has no value"));
                    }
                    let quote = *b.get(i + 1).ok_or("end of input")?;
                    if quote != b'"' && quote != b'\'' {
                        return err(i, &format!("attribute {attr} is not quoted"));
                    }
                    let start = i + 2;
                    let len = doc[start..]
                        .find(char::from(quote))
                        .ok_or(format!("byte {i}: unclosed value"))?;
                    let value = &doc[start..start + len];
                    if value.contains('<') {
                        return err(i, &format!("raw < in attribute {attr}"));
                    }
                    entities(value).map_err(|e| format!("byte {i}: {e}"))?;
                    i = start + len + 1;
                }
            }
        }
        if let Some(open) = stack.pop() {
            return Err(format!("<{open}> is never closed"));
        }
        if roots != 1 {
            return Err("no root element".into());
        }
        Ok(names)
    }

    fn name_at(doc: &str, i: &mut usize) -> Option<String> {
        let start = *i;
        let ok = |c: char, first: bool| {
            c.is_ascii_alphabetic()
                || c == '_'
                || c == ':'
                || (!first && (c.is_ascii_digit() || c == '-' || c == '.'))
        };
        for (k, c) in doc[start..].char_indices() {
            if !ok(c, k == 0) {
                *i = start + k;
                return (k > 0).then(|| doc[start..start + k].to_string());
            }
        }
        None
    }

    /// Every `&` starts a predefined or numeric entity.
    fn entities(text: &str) -> Result<(), String> {
        for (k, _) in text.match_indices('&') {
            let tail = &text[k + 1..];
            let end = tail.find(';').ok_or(format!("bare & in {text:?}"))?;
            let name = &tail[..end];
            let numeric = name.strip_prefix("#x").map_or_else(
                || {
                    name.strip_prefix('#')
                        .is_some_and(|d| !d.is_empty() && d.chars().all(|c| c.is_ascii_digit()))
                },
                |h| !h.is_empty() && h.chars().all(|c| c.is_ascii_hexdigit()),
            );
            if !numeric && !["amp", "lt", "gt", "quot", "apos"].contains(&name) {
                return Err(format!("unknown entity &{name}; in {text:?}"));
            }
        }
        Ok(())
    }

    #[test]
    fn the_checker_rejects_what_is_not_well_formed() {
        assert!(well_formed("<a x=\"1\"><b/>t &amp; u</a>").is_ok());
        assert!(well_formed("<!DOCTYPE html>\n<html><p>x</p></html>\n").is_ok());
        for bad in [
            "<a><b></a></b>",
            "<a>",
            "<a x=1/>",
            "<a x=\"<\"/>",
            "<a>&</a>",
            "<a>&nbsp;</a>",
            "<a>1 < 2</a>",
            "<a/><b/>",
            "<a x=\"1\" x=\"2\"/>",
            "text<a/>",
        ] {
            assert!(well_formed(bad).is_err(), "accepted {bad:?}");
        }
    }
}
