//! Every command the documentation shows still works: the shell blocks (```` ```sh ````) of
//! `README.md` and `docs/**/*.md` are read, and each command that starts with `fxtrack`,
//! `target/release/fxtrack`, `cargo run --release --` or a Python script of `sitl/` is checked.
//!
//! - fxtrack commands are parsed with fxtrack's own command line (`fxtrack::cli::Cli`), so a
//!   subcommand, flag or value that does not exist fails here; those that run offline in
//!   well under a second (`sim`, and `params list|get|export|doc`) are also run, in a scratch
//!   directory, and must exit 0. Options a `demo` passes to the stub (`--stub-arg=--X`) are
//!   checked against the stub's `--help`.
//! - Python scripts and modules of `sitl/` (`python -m fxsitl`, run from `sitl/`) are run with
//!   `--help` in the project's SITL environment, and every `--flag` the document gives them
//!   must appear in that help.
//!
//! The two Quickstart commands (`cargo run --release -- demo`, `cargo test --release`) are
//! left to CI, which runs them anyway. Shell variables set in a block (`PY=...`) are expanded
//! in its later lines; comments, `\` line continuations and quotes are handled like a shell.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Parser;
use fxtrack::sitl::{ensure_python, project_root};

/// One command found in a document.
#[derive(Debug, Clone, PartialEq, Eq)]
struct DocCommand {
    /// `README.md:42`.
    at: String,
    /// The words, after variable expansion, comments and continuations.
    words: Vec<String>,
}

/// What a command is, for checking.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Kind {
    /// fxtrack's own arguments (after `fxtrack`, or `cargo run --release --`).
    Fxtrack(Vec<String>),
    /// A Python script of `sitl/` (path relative to the root) and its arguments.
    Script(String, Vec<String>),
    /// `python -m MODULE` of a package of `sitl/` (run from `sitl/`) and its arguments.
    Module(String, Vec<String>),
    /// A Quickstart command, or a command of another tool: not checked here.
    Skip,
}

/// Splits a shell line into words: quotes, backslash escapes, and a `#` comment at the start
/// of a word. `&&`, `;` and `|` end the words of one command; the rest of the line is
/// returned as further commands.
fn shell_words(line: &str) -> Vec<Vec<String>> {
    let mut commands = vec![Vec::new()];
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = line.chars().peekable();
    let end_word = |word: &mut String, in_word: &mut bool, commands: &mut Vec<Vec<String>>| {
        if *in_word {
            commands
                .last_mut()
                .expect("one command at least")
                .push(std::mem::take(word));
            *in_word = false;
        }
    };
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                for q in chars.by_ref() {
                    if q == '\'' {
                        break;
                    }
                    word.push(q);
                }
            }
            '"' => {
                in_word = true;
                while let Some(q) = chars.next() {
                    match q {
                        '"' => break,
                        '\\' => word.extend(chars.next()),
                        _ => word.push(q),
                    }
                }
            }
            '\\' => {
                in_word = true;
                word.extend(chars.next());
            }
            '#' if !in_word => break,
            '&' | ';' | '|' => {
                end_word(&mut word, &mut in_word, &mut commands);
                while chars.peek().is_some_and(|n| matches!(n, '&' | '|')) {
                    chars.next();
                }
                commands.push(Vec::new());
            }
            c if c.is_whitespace() => end_word(&mut word, &mut in_word, &mut commands),
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    end_word(&mut word, &mut in_word, &mut commands);
    commands.retain(|c| !c.is_empty());
    commands
}

/// The commands of the `sh` blocks of one document.
fn commands_in(name: &str, text: &str) -> Vec<DocCommand> {
    let mut out = Vec::new();
    let mut in_block = false;
    let mut vars: BTreeMap<String, String> = BTreeMap::new();
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(lang) = trimmed.strip_prefix("```") {
            if in_block {
                in_block = false;
            } else {
                in_block = matches!(lang.trim(), "sh" | "bash" | "shell" | "console");
                vars.clear();
            }
            pending = None;
            continue;
        }
        if !in_block {
            continue;
        }
        let (start, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        let body = trimmed.strip_prefix("$ ").unwrap_or(trimmed);
        // A trailing backslash (outside a comment) continues the command on the next line.
        if let Some(head) = body.trim_end().strip_suffix('\\')
            && !head.contains(" #")
        {
            joined.push_str(head);
            joined.push(' ');
            pending = Some((start, joined));
            continue;
        }
        joined.push_str(body);
        for words in shell_words(&joined) {
            // `NAME=value` alone is a variable for the block's later lines.
            if let [only] = words.as_slice()
                && let Some((k, v)) = only.split_once('=')
                && !k.is_empty()
                && k.chars().all(|c| c.is_ascii_uppercase() || c == '_')
            {
                vars.insert(k.to_owned(), v.to_owned());
                continue;
            }
            let words: Vec<String> = words
                .into_iter()
                .map(|w| {
                    vars.iter()
                        .fold(w, |w, (k, v)| w.replace(&format!("${k}"), v))
                })
                .collect();
            out.push(DocCommand {
                at: format!("{name}:{start}"),
                words,
            });
        }
    }
    out
}

fn is_python(word: &str) -> bool {
    let base = word.rsplit('/').next().unwrap_or(word);
    base == "python" || base == "python3"
}

/// What `words` is (`root`: the repository, to tell modules of `sitl/` from other tools).
fn classify(words: &[String], root: &Path) -> Kind {
    let w: Vec<&str> = words.iter().map(String::as_str).collect();
    match w.as_slice() {
        ["cargo", "run", "--release"] | ["cargo", "test", "--release"] => Kind::Skip,
        ["cargo", "run", "--release", "--", "demo"] => Kind::Skip,
        ["cargo", "run", "--release", "--", rest @ ..] => {
            Kind::Fxtrack(rest.iter().map(|s| (*s).to_owned()).collect())
        }
        [exe, rest @ ..] if *exe == "fxtrack" || exe.ends_with("target/release/fxtrack") => {
            Kind::Fxtrack(rest.iter().map(|s| (*s).to_owned()).collect())
        }
        [py, "-m", module, rest @ ..]
            if is_python(py)
                && module
                    .split('.')
                    .next()
                    .is_some_and(|top| !top.is_empty() && root.join("sitl").join(top).is_dir()) =>
        {
            Kind::Module(
                (*module).to_owned(),
                rest.iter().map(|s| (*s).to_owned()).collect(),
            )
        }
        [py, script, rest @ ..]
            if is_python(py) && script.starts_with("sitl/") && script.ends_with(".py") =>
        {
            Kind::Script(
                (*script).to_owned(),
                rest.iter().map(|s| (*s).to_owned()).collect(),
            )
        }
        _ => Kind::Skip,
    }
}

/// The `--flags` of `args` (the part before `=`).
fn flags(args: &[String]) -> Vec<String> {
    args.iter()
        .filter(|a| a.starts_with("--") && a.len() > 2)
        .map(|a| a.split_once('=').map_or(a.as_str(), |(f, _)| f).to_owned())
        .collect()
}

/// Whether `help` mentions `flag` as a whole option (`--seed` is not `--seeds`).
fn help_has(help: &str, flag: &str) -> bool {
    help.match_indices(flag).any(|(i, _)| {
        let next = help[i + flag.len()..].chars().next();
        !next.is_some_and(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    })
}

/// Checks an fxtrack command line with fxtrack's own parser.
fn parse_fxtrack(args: &[String]) -> Result<fxtrack::cli::Cli, String> {
    fxtrack::cli::Cli::try_parse_from(
        std::iter::once("fxtrack".to_owned()).chain(args.iter().cloned()),
    )
    .map_err(|e| e.to_string())
}

/// Whether a parsed command runs offline, quickly and without side effects in the repository.
fn runs_here(cli: &fxtrack::cli::Cli) -> bool {
    use fxtrack::cli::Command;
    use fxtrack::params::cli::ParamsCommand;
    match &cli.command {
        Command::Sim(_) => true,
        Command::Params(p) => matches!(
            p.command,
            ParamsCommand::List
                | ParamsCommand::Get { .. }
                | ParamsCommand::Export { .. }
                | ParamsCommand::Doc
        ),
        _ => false,
    }
}

/// `args` with every word that names a file of the repository made absolute, so that a
/// command run in a scratch directory finds `config/...` as the document means it.
fn rooted(args: &[String], root: &Path) -> Vec<String> {
    args.iter()
        .map(|a| {
            let (flag, value) = match a.split_once('=') {
                Some((f, v)) if f.starts_with("--") => (Some(f), v),
                _ => (None, a.as_str()),
            };
            if value.contains('/') && root.join(value).exists() {
                let abs = root.join(value).display().to_string();
                flag.map_or(abs.clone(), |f| format!("{f}={abs}"))
            } else {
                a.clone()
            }
        })
        .collect()
}

/// The help text of a Python entry point, cached.
fn python_help(
    cache: &mut BTreeMap<String, Result<String, String>>,
    python: &Path,
    root: &Path,
    key: &str,
) -> Result<String, String> {
    cache
        .entry(key.to_owned())
        .or_insert_with(|| {
            let mut cmd = Command::new(python);
            if !key.ends_with(".py") {
                // A module of sitl/: its file or its package's __main__.py must exist.
                let base = root.join("sitl").join(key.replace('.', "/"));
                if !base.with_extension("py").is_file() && !base.join("__main__.py").is_file() {
                    return Err(format!("module {key} does not exist in sitl/"));
                }
                cmd.args(["-m", key, "--help"])
                    .current_dir(root.join("sitl"));
            } else {
                if !root.join(key).is_file() {
                    return Err(format!("{key} does not exist"));
                }
                cmd.arg(root.join(key)).arg("--help").current_dir(root);
            }
            let out = cmd.output().map_err(|e| format!("cannot run {key}: {e}"))?;
            if out.status.success() {
                Ok(String::from_utf8_lossy(&out.stdout).into_owned())
            } else {
                Err(format!(
                    "{key} --help exited {}: {}",
                    out.status,
                    String::from_utf8_lossy(&out.stderr)
                ))
            }
        })
        .clone()
}

/// Checks that every `--flag` of `args` is in the help of the Python entry point `key`.
#[allow(clippy::too_many_arguments)] // one call site each for scripts and the stub
fn check_python(
    helps: &mut BTreeMap<String, Result<String, String>>,
    python: &Path,
    root: &Path,
    key: &str,
    args: &[String],
    at: &str,
    shown: &str,
    problems: &mut Vec<String>,
) {
    match python_help(helps, python, root, key) {
        Ok(help) => {
            for f in flags(args) {
                if !help_has(&help, &f) {
                    problems.push(format!("{at}: `{shown}`: {key} has no option {f}"));
                }
            }
        }
        Err(e) => problems.push(format!("{at}: `{shown}`: {e}")),
    }
}

/// Every problem with the commands of `docs`, one line each.
fn check(docs: &[DocCommand], root: &Path, run: bool) -> (Vec<String>, usize) {
    let mut problems = Vec::new();
    let mut checked = 0;
    let mut helps = BTreeMap::new();
    let mut python: Option<PathBuf> = None;
    let mut py = |problems: &mut Vec<String>| -> Option<PathBuf> {
        if python.is_none() {
            match ensure_python(root) {
                Ok(p) => python = Some(p),
                Err(e) => problems.push(format!("no SITL Python environment: {e}")),
            }
        }
        python.clone()
    };
    let scratch = root
        .join("target")
        .join("test-scratch")
        .join(format!("docs-commands-{}", std::process::id()));
    for c in docs {
        let shown = c.words.join(" ");
        match classify(&c.words, root) {
            Kind::Skip => {}
            Kind::Fxtrack(args) => {
                checked += 1;
                let cli = match parse_fxtrack(&args) {
                    Ok(cli) => cli,
                    Err(e) => {
                        let first = e.lines().next().unwrap_or_default().to_owned();
                        problems.push(format!("{}: `{shown}`: {first}", c.at));
                        continue;
                    }
                };
                // What a demo hands the stub must be an option the stub has.
                let stub_args: Vec<String> = args
                    .iter()
                    .filter_map(|a| a.strip_prefix("--stub-arg="))
                    .map(str::to_owned)
                    .collect();
                if !stub_args.is_empty()
                    && let Some(p) = py(&mut problems)
                {
                    match python_help(&mut helps, &p, root, "fxsitl") {
                        Ok(help) => {
                            for f in flags(&stub_args) {
                                if !help_has(&help, &f) {
                                    problems.push(format!(
                                        "{}: `{shown}`: the stub has no option {f}",
                                        c.at
                                    ));
                                }
                            }
                        }
                        Err(e) => problems.push(format!("{}: {e}", c.at)),
                    }
                }
                if run && runs_here(&cli) {
                    std::fs::create_dir_all(&scratch).expect("scratch directory");
                    let out = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
                        .args(rooted(&args, root))
                        .current_dir(&scratch)
                        .output()
                        .expect("run fxtrack");
                    if !out.status.success() {
                        problems.push(format!(
                            "{}: `{shown}` exited {}: {}",
                            c.at,
                            out.status,
                            String::from_utf8_lossy(&out.stderr).trim()
                        ));
                    }
                }
            }
            Kind::Script(key, args) => {
                checked += 1;
                if let Some(p) = py(&mut problems) {
                    check_python(
                        &mut helps,
                        &p,
                        root,
                        &key,
                        &args,
                        &c.at,
                        &shown,
                        &mut problems,
                    );
                }
            }
            Kind::Module(module, args) => {
                checked += 1;
                if let Some(p) = py(&mut problems) {
                    check_python(
                        &mut helps,
                        &p,
                        root,
                        &module,
                        &args,
                        &c.at,
                        &shown,
                        &mut problems,
                    );
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    (problems, checked)
}

/// README.md and every markdown file under docs/, in a stable order.
fn documents(root: &Path) -> Vec<(String, String)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        let mut paths: Vec<PathBuf> = entries.map(|e| e.expect("dir entry").path()).collect();
        paths.sort();
        for p in paths {
            if p.is_dir() {
                walk(&p, root, out);
            } else if p.extension().is_some_and(|x| x == "md") {
                let name = p
                    .strip_prefix(root)
                    .expect("under root")
                    .display()
                    .to_string();
                out.push((name, std::fs::read_to_string(&p).expect("read markdown")));
            }
        }
    }
    let mut out = vec![(
        "README.md".to_owned(),
        std::fs::read_to_string(root.join("README.md")).expect("README.md"),
    )];
    walk(&root.join("docs"), root, &mut out);
    out
}

#[test]
fn every_command_in_the_readme_and_docs_works() {
    let root = project_root();
    let docs = documents(&root);
    let commands: Vec<DocCommand> = docs
        .iter()
        .flat_map(|(name, text)| commands_in(name, text))
        .collect();
    let (problems, checked) = check(&commands, &root, true);
    // A reader that finds nothing would pass vacuously.
    let readme = commands
        .iter()
        .filter(|c| c.at.starts_with("README.md:") && classify(&c.words, &root) != Kind::Skip)
        .count();
    assert!(
        readme >= 10,
        "only {readme} checkable commands found in README.md"
    );
    assert!(
        checked >= 40,
        "only {checked} commands checked in README.md and docs/"
    );
    assert!(
        problems.is_empty(),
        "commands in the documentation that do not work (fix the document or the command):\n{}",
        problems.join("\n")
    );
}

/// The relative links and images of a markdown text (`[x](path)`, `![x](path)`), without
/// their `#anchor`; web links and pure anchors are left out.
fn local_links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(end) = rest.find(')') else { break };
        let target = rest[..end].split('#').next().unwrap_or_default();
        if !target.is_empty() && !target.contains("://") && !target.starts_with("mailto:") {
            out.push(target.to_owned());
        }
        rest = &rest[end..];
    }
    out
}

#[test]
fn every_link_and_image_of_the_docs_exists() {
    let root = project_root();
    let mut missing = Vec::new();
    for (name, text) in documents(&root) {
        let dir = root.join(&name).parent().expect("a file").to_path_buf();
        for link in local_links(&text) {
            // The real-autopilot page is written apart from these pages; checked once it exists.
            if link.ends_with("real-autopilots.md") && !dir.join(&link).exists() {
                continue;
            }
            if !dir.join(&link).exists() {
                missing.push(format!("{name}: {link}"));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "links to files that do not exist:\n{}",
        missing.join("\n")
    );
    assert_eq!(
        local_links("see [a](docs/a.md#x), ![b](images/b.png), [w](https://x.org/y), [c](#top)"),
        ["docs/a.md", "images/b.png"]
    );
}

#[test]
fn a_missing_subcommand_or_flag_fails_the_check() {
    let doc = "\
text

```sh
fxtrack fly --connection udpin:0.0.0.0:14540 --no-such-flag 3   # a comment
cargo run --release -- params frobnicate
target/release/fxtrack sim --rate 50 \\
    --pos-noise 0.02
cargo run --release -- demo
cargo test --release
pip install something
```

```text
fxtrack not-a-command   # not a shell block: ignored
```
";
    let commands = commands_in("X.md", doc);
    assert_eq!(commands.len(), 6, "{commands:#?}");
    assert_eq!(commands[2].at, "X.md:6");
    assert_eq!(
        commands[2].words,
        [
            "target/release/fxtrack",
            "sim",
            "--rate",
            "50",
            "--pos-noise",
            "0.02"
        ]
    );
    let root = project_root();
    let (problems, checked) = check(&commands, &root, false);
    assert_eq!(
        checked, 3,
        "the quickstart and foreign commands are skipped"
    );
    assert_eq!(problems.len(), 2, "{problems:#?}");
    assert!(problems[0].starts_with("X.md:4:"), "{problems:#?}");
    assert!(problems[0].contains("--no-such-flag"), "{problems:#?}");
    assert!(problems[1].starts_with("X.md:5:"), "{problems:#?}");
    assert!(problems[1].contains("frobnicate"), "{problems:#?}");
}

#[test]
fn a_script_flag_that_does_not_exist_fails_the_check() {
    let doc = "```sh\n\
PY=target/sitl-venv/bin/python\n\
$PY sitl/clients/gcs_client.py --connect udpin:127.0.0.1:14550 list\n\
python3 sitl/bench/bench_robust.py --quick --no-such-option\n\
python3 sitl/bench/no_such_script.py --help\n\
cd sitl && ../target/sitl-venv/bin/python -m fxsitl --autopilot px4 --nope\n\
cd sitl && python3 -m fxsitl.nothing_here --help\n\
python3 -m venv target/some-venv\n\
cargo run --release -- demo --stub-arg=--pos-noise=0.02 --stub-arg=--not-a-stub-option=1\n\
```\n";
    let commands = commands_in("Y.md", doc);
    let root = project_root();
    let (problems, checked) = check(&commands, &root, false);
    assert_eq!(checked, 6, "{commands:#?}");
    let joined = problems.join("\n");
    assert_eq!(problems.len(), 5, "{joined}");
    assert!(
        joined.contains("module fxsitl.nothing_here does not exist"),
        "{joined}"
    );
    assert!(
        joined.contains("bench_robust.py has no option --no-such-option"),
        "{joined}"
    );
    assert!(
        joined.contains("no_such_script.py does not exist"),
        "{joined}"
    );
    assert!(joined.contains("fxsitl has no option --nope"), "{joined}");
    assert!(
        joined.contains("the stub has no option --not-a-stub-option"),
        "{joined}"
    );
}

#[test]
fn shell_words_follow_the_shell() {
    assert_eq!(
        shell_words(r#"a "b c" 'd e' f\ g # h"#),
        [vec!["a", "b c", "d e", "f g"]]
    );
    assert_eq!(
        shell_words("cd sitl && python -m fxsitl --x; echo hi | cat"),
        [
            vec!["cd", "sitl"],
            vec!["python", "-m", "fxsitl", "--x"],
            vec!["echo", "hi"],
            vec!["cat"]
        ]
    );
    assert_eq!(shell_words("a#b"), [vec!["a#b"]]);
    assert!(help_has("  --seed N\n", "--seed"));
    assert!(!help_has("  --seeds K\n", "--seed"));
}
