//! Files are written whole or not at all: into a temporary file beside the target, then renamed.
//! Folders exid publishes replace only a folder of the same kind that exid wrote: exid never
//! deletes what it did not write.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut file = tempfile::NamedTempFile::new_in(dir).with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    file.write_all(bytes).and_then(|_| file.as_file().sync_all()).with_context(|| format!("writing {}", path.display()))?;
    // Temporary files are private (0600); what they become is an ordinary file.
    set_readable(file.path())?;
    file.persist(path).map_err(|e| e.error).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

/// rw-r--r--, as files made by `std::fs::write` usually are.
pub fn set_readable(path: &Path) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644)).with_context(|| format!("setting the permissions of {}", path.display()))
}

/// A kind of folder exid writes whole: the files it holds, the first being the record that
/// says what the folder is.
#[derive(Debug, Clone, Copy)]
pub struct FolderKind {
    pub what: &'static str,
    pub files: &'static [&'static str],
}

pub const DATASET: FolderKind = FolderKind { what: "dataset", files: &["manifest.json", "transitions.npz"] };
pub const TEACHER: FolderKind = FolderKind { what: "teacher", files: &["teacher.json", "teacher.safetensors"] };
pub const DYNAMICS: FolderKind = FolderKind { what: "dynamics model", files: &["dynamics.json", "dynamics.safetensors"] };
pub const CHECKPOINT: FolderKind = FolderKind { what: "checkpoint", files: &["position.json", "state.safetensors"] };

/// Whether exid may replace `dir` with a new folder of `kind`: it does not exist, is empty, or
/// holds that kind's record (a JSON object) and nothing but that kind's files. Anything else is
/// refused with the path and what is in the way.
pub fn ensure_replaceable(dir: &Path, kind: FolderKind) -> Result<()> {
    let refuse = |why: String| {
        Err(crate::input_error!(
            "{}: {why}; exid replaces only a {} folder that it wrote (choose another --out, or move it away yourself)",
            dir.display(),
            kind.what
        ))
    };
    let metadata = match std::fs::symlink_metadata(dir) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => return Err(crate::input_error!("{}: cannot inspect the output folder: {error}", dir.display())),
    };
    if !metadata.is_dir() {
        return refuse(if metadata.is_symlink() { "is a symbolic link".into() } else { "is a file, not a folder".into() });
    }
    let entries = std::fs::read_dir(dir).map_err(|e| crate::input_error!("{}: cannot list the output folder: {e}", dir.display()))?;
    let mut names = Vec::new();
    for entry in entries {
        let entry = entry.with_context(|| format!("listing {}", dir.display()))?;
        names.push(entry.file_name().to_string_lossy().into_owned());
    }
    if names.is_empty() {
        return Ok(());
    }
    names.sort();
    if let Some(foreign) = names.iter().find(|name| !kind.files.contains(&name.as_str())) {
        return refuse(format!("it holds '{foreign}', which is not part of an exid {}", kind.what));
    }
    let record = dir.join(kind.files[0]);
    let recognised = std::fs::read(&record).ok().and_then(|bytes| serde_json::from_slice::<serde_json::Value>(&bytes).ok()).is_some_and(|v| v.is_object());
    if !recognised {
        return refuse(format!("it has no readable {} record ({})", kind.what, kind.files[0]));
    }
    Ok(())
}

/// `output` is none of `inputs` and lies inside none of them: replacing it must not touch them.
pub fn ensure_distinct(output: &Path, inputs: &[&Path]) -> Result<()> {
    let resolve = |path: &Path| std::path::absolute(path).map(|p| std::fs::canonicalize(&p).unwrap_or(p)).unwrap_or_else(|_| path.to_path_buf());
    let out = resolve(output);
    for input in inputs {
        let input_path = resolve(input);
        if out == input_path || out.starts_with(&input_path) || input_path.starts_with(&out) {
            return Err(crate::input_error!(
                "--out {} overlaps the input {}: exid writes its output beside its inputs, never over them",
                output.display(),
                input.display()
            ));
        }
    }
    Ok(())
}

/// Build folder `dir` whole or not at all: `build` fills a staging folder beside it, which then
/// replaces `dir` (only if [`ensure_replaceable`] allows it, checked before and after the build).
/// A failure leaves no partial folder behind.
pub fn publish_dir<T>(dir: &Path, kind: FolderKind, build: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    ensure_replaceable(dir, kind)?;
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let staging = tempfile::Builder::new().prefix(".exid-staging-").tempdir_in(parent).with_context(|| format!("creating a temporary folder in {}", parent.display()))?;
    let value = build(staging.path())?;
    ensure_replaceable(dir, kind)?;
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("replacing {}", dir.display()))?;
    }
    let staged = staging.keep();
    std::fs::rename(&staged, dir).with_context(|| format!("renaming {} to {}", staged.display(), dir.display()))?;
    Ok(value)
}

/// An exclusive lock on `path` (created if need be), held while the returned file lives; if
/// another process holds it, an error names the folder instead of waiting.
pub fn lock_folder(path: &Path, what: &str) -> Result<std::fs::File> {
    let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(path).with_context(|| format!("creating the lock {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            let folder = path.parent().unwrap_or(path);
            anyhow::bail!("{}: another exid process is working in this {what} (it holds {}); wait for it to end", folder.display(), path.display())
        }
        Err(std::fs::TryLockError::Error(error)) => Err(error).with_context(|| format!("locking {}", path.display())),
    }
}

/// A text file exid reads as input (rules, predicates, settings, specs): a missing file, a folder
/// or bytes that are not UTF-8 are input errors naming the file (and the line and column of the
/// first bad byte).
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| crate::input_error!("{}: cannot read the {what}: {}", path.display(), io_reason(&e)))?;
    String::from_utf8(bytes).map_err(|error| {
        let valid = &error.as_bytes()[..error.utf8_error().valid_up_to()];
        let valid = std::str::from_utf8(valid).expect("the prefix is valid");
        let (line, col) = line_col(valid, valid.len());
        crate::input_error!("{}:{line}:{col}: the {what} is not UTF-8 text (byte 0x{:02x})", path.display(), error.as_bytes()[valid.len()])
    })
}

/// The 1-based line and column (in chars) of byte `offset` of `text`.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset];
    (before.matches('\n').count() + 1, before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1)
}

/// An I/O error in words, without Rust's "(os error N)" suffix.
pub fn io_reason(error: &std::io::Error) -> String {
    match error.kind() {
        std::io::ErrorKind::NotFound => "no such file or folder".into(),
        std::io::ErrorKind::PermissionDenied => "permission denied".into(),
        std::io::ErrorKind::IsADirectory => "it is a folder, not a file".into(),
        std::io::ErrorKind::StorageFull => "no space left on the device".into(),
        _ => {
            let text = error.to_string();
            text.split(" (os error").next().unwrap_or(&text).to_string()
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn writes_whole_files_and_leaves_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/out.txt");
        super::write_atomic(&path, b"one").unwrap();
        super::write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(path.parent().unwrap()).unwrap().count(), 1);
    }

    #[test]
    fn only_empty_or_same_kind_folders_are_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("teacher");
        super::publish_dir(&out, super::TEACHER, |s| Ok(std::fs::write(s.join("teacher.json"), "{}")?)).unwrap();
        super::publish_dir(&out, super::TEACHER, |s| Ok(std::fs::write(s.join("teacher.json"), "{\"v\": 2}")?)).unwrap();
        assert_eq!(std::fs::read_to_string(out.join("teacher.json")).unwrap(), "{\"v\": 2}");
        std::fs::write(out.join("keep.txt"), "mine").unwrap();
        let error = super::publish_dir(&out, super::TEACHER, |_| Ok(())).unwrap_err();
        assert!(error.to_string().contains("'keep.txt'"), "{error}");
        assert_eq!(std::fs::read_to_string(out.join("keep.txt")).unwrap(), "mine");
        // Another kind's folder is not ours to replace either.
        std::fs::remove_file(out.join("keep.txt")).unwrap();
        assert!(super::publish_dir(&out, super::DATASET, |_| Ok(())).is_err());
        assert!(out.join("teacher.json").is_file());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no staging folder left");
    }

    #[test]
    fn outputs_over_inputs_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("data");
        std::fs::create_dir(&input).unwrap();
        assert!(super::ensure_distinct(&input, &[&input]).is_err());
        assert!(super::ensure_distinct(&input.join("sub"), &[&input]).is_err());
        assert!(super::ensure_distinct(dir.path(), &[&input]).is_err());
        assert!(super::ensure_distinct(&dir.path().join("other"), &[&input]).is_ok());
    }
}
