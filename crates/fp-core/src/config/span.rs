//! Where a key sits in the TOML source: byte spans and line/column numbers for error
//! messages that point at the offending line.

/// Byte span of the value of dotted `key` (`time.dt`, `model.knee.valve`) in `src`, or of
/// the closest existing parent table when the key itself is absent.
pub fn locate_key(src: &str, key: &str) -> Option<std::ops::Range<usize>> {
    let doc = toml::de::DeTable::parse(src).ok()?;
    let mut table = doc.get_ref();
    let mut best: Option<std::ops::Range<usize>> = None;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let Some((k, v)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == *part) else {
            return best;
        };
        let span = if i + 1 == parts.len() {
            v.span()
        } else {
            k.span()
        };
        best = Some(span);
        match v.get_ref() {
            toml::de::DeValue::Table(t) if i + 1 < parts.len() => table = t,
            _ => return best,
        }
    }
    best
}

/// 1-based line and column of byte `offset` in `src`.
pub fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let before = &src[..offset.min(src.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rsplit('\n')
        .next()
        .map(|s| s.chars().count())
        .unwrap_or(0)
        + 1;
    (line, col)
}

/// Dotted key whose value contains byte `offset` of `src` (the innermost one), if any.
pub fn key_at(src: &str, offset: usize) -> Option<String> {
    fn walk(
        t: &toml::de::DeTable,
        prefix: &str,
        offset: usize,
        best: &mut Option<(String, usize)>,
    ) {
        for (k, v) in t.iter() {
            let path = if prefix.is_empty() {
                k.get_ref().to_string()
            } else {
                format!("{prefix}.{}", k.get_ref())
            };
            let span = v.span();
            let kspan = k.span();
            let hit = (span.start <= offset && offset < span.end.max(span.start + 1))
                || (kspan.start <= offset && offset < kspan.end);
            if hit {
                let len = span.end - span.start;
                if best.as_ref().is_none_or(|(_, l)| len <= *l) {
                    *best = Some((path.clone(), len));
                }
            }
            if let toml::de::DeValue::Table(inner) = v.get_ref() {
                walk(inner, &path, offset, best);
            }
        }
    }
    let doc = toml::de::DeTable::parse(src).ok()?;
    let mut best = None;
    walk(doc.get_ref(), "", offset, &mut best);
    best.map(|(k, _)| k)
}
