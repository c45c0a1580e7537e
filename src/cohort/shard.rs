//! Shards: row r of a manifest belongs to shard r mod N (docs/cohorts.md#sharding), so the
//! split is the same on every re-run, and rows appended to a manifest never move an existing
//! row to another shard.

use super::CohortError;

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// This shard, 0 ≤ index < count.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole manifest.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// `I/N`, 0-based.
    pub fn parse(s: &str) -> Result<Shard, CohortError> {
        let bad = |m: String| CohortError::Shard { what: format!("--shard {s}"), message: m };
        let (i, n) = s.split_once('/').ok_or_else(|| bad("expected I/N (0-based shard I of N)".into()))?;
        let index: usize = i.trim().parse().map_err(|_| bad(format!("`{i}` is not a shard number")))?;
        let count: usize = n.trim().parse().map_err(|_| bad(format!("`{n}` is not a shard count")))?;
        Self::new(index, count).map_err(bad)
    }

    fn new(index: usize, count: usize) -> Result<Shard, String> {
        if count == 0 {
            return Err("the shard count must be at least 1".into());
        }
        if index >= count {
            return Err(format!("shard {index} of {count}: shards are numbered 0 to {}", count - 1));
        }
        Ok(Shard { index, count })
    }

    /// The shard of this process: `flag` (`--shard I/N`) if given; else a Slurm array task
    /// (`SLURM_ARRAY_TASK_ID` − `SLURM_ARRAY_TASK_MIN` of `SLURM_ARRAY_TASK_COUNT`); else a
    /// Kubernetes Indexed Job (`JOB_COMPLETION_INDEX` of `count`, from `--shards N` or
    /// `B3D_SHARDS`); else the whole manifest.
    pub fn resolve(flag: Option<&str>, count: Option<usize>) -> Result<Shard, CohortError> {
        Self::resolve_with(flag, count, |k| std::env::var(k).ok())
    }

    /// [`Shard::resolve`] with the environment given as a lookup (for tests).
    pub fn resolve_with(
        flag: Option<&str>,
        count: Option<usize>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Shard, CohortError> {
        if let Some(f) = flag {
            return Self::parse(f);
        }
        let num = |k: &str| -> Result<Option<usize>, CohortError> {
            match env(k) {
                None => Ok(None),
                Some(v) => v.trim().parse().map(Some).map_err(|_| CohortError::Shard {
                    what: k.to_string(),
                    message: format!("`{v}` is not a non-negative integer"),
                }),
            }
        };
        if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let Some(n) = num("SLURM_ARRAY_TASK_COUNT")? else {
                return Err(CohortError::Shard {
                    what: "SLURM_ARRAY_TASK_ID".into(),
                    message: "set without SLURM_ARRAY_TASK_COUNT; give --shard I/N".into(),
                });
            };
            let i = id.checked_sub(min).ok_or_else(|| CohortError::Shard {
                what: "SLURM_ARRAY_TASK_ID".into(),
                message: format!("{id} is below SLURM_ARRAY_TASK_MIN {min}"),
            })?;
            // An array with a step (--array=0-15:2) has gaps the count does not show.
            return Self::new(i, n).map_err(|m| CohortError::Shard {
                what: "SLURM_ARRAY_TASK_ID".into(),
                message: format!("{m} (an array with gaps or a step needs --shard I/N)"),
            });
        }
        if let Some(i) = num("JOB_COMPLETION_INDEX")? {
            let n = match count {
                Some(n) => n,
                None => num("B3D_SHARDS")?.ok_or_else(|| CohortError::Shard {
                    what: "JOB_COMPLETION_INDEX".into(),
                    message: "a Kubernetes index needs the shard count: --shards N or B3D_SHARDS".into(),
                })?,
            };
            return Self::new(i, n).map_err(|m| CohortError::Shard { what: "JOB_COMPLETION_INDEX".into(), message: m });
        }
        match count {
            Some(n) if n > 1 => Err(CohortError::Shard {
                what: format!("--shards {n}"),
                message: "no shard index: give --shard I/N, or run as a Slurm array or Kubernetes Indexed Job".into(),
            }),
            _ => Ok(Shard::ALL),
        }
    }

    /// Whether row `index` (0-based, manifest order) is this shard's.
    pub fn owns(&self, index: usize) -> bool {
        index % self.count == self.index
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| vars.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
    }

    #[test]
    fn flags_and_schedulers_give_the_shard() {
        assert_eq!(Shard::resolve_with(Some("2/5"), None, env(&[])).unwrap(), Shard { index: 2, count: 5 });
        let slurm = [("SLURM_ARRAY_TASK_ID", "4"), ("SLURM_ARRAY_TASK_MIN", "1"), ("SLURM_ARRAY_TASK_COUNT", "8")];
        assert_eq!(Shard::resolve_with(None, None, env(&slurm)).unwrap(), Shard { index: 3, count: 8 });
        let k8s = [("JOB_COMPLETION_INDEX", "7")];
        assert_eq!(Shard::resolve_with(None, Some(16), env(&k8s)).unwrap(), Shard { index: 7, count: 16 });
        let k8s_env = [("JOB_COMPLETION_INDEX", "0"), ("B3D_SHARDS", "3")];
        assert_eq!(Shard::resolve_with(None, None, env(&k8s_env)).unwrap(), Shard { index: 0, count: 3 });
        assert_eq!(Shard::resolve_with(None, None, env(&[])).unwrap(), Shard::ALL);
        // The flag wins over the environment.
        assert_eq!(Shard::resolve_with(Some("0/2"), None, env(&slurm)).unwrap(), Shard { index: 0, count: 2 });
    }

    #[test]
    fn bad_shards_say_why() {
        for (flag, count, vars, want) in [
            (Some("3/3"), None, vec![], "numbered 0 to 2"),
            (Some("1/0"), None, vec![], "at least 1"),
            (Some("x"), None, vec![], "expected I/N"),
            (None, None, vec![("SLURM_ARRAY_TASK_ID", "3")], "SLURM_ARRAY_TASK_COUNT"),
            (None, None, vec![("SLURM_ARRAY_TASK_ID", "9"), ("SLURM_ARRAY_TASK_COUNT", "4")], "with gaps"),
            (None, None, vec![("JOB_COMPLETION_INDEX", "2")], "--shards N"),
            (None, Some(4), vec![], "no shard index"),
            (None, None, vec![("SLURM_ARRAY_TASK_ID", "one")], "not a non-negative integer"),
        ] {
            let e = Shard::resolve_with(flag, count, env(&vars)).unwrap_err().to_string();
            assert!(e.contains(want), "{flag:?} {vars:?}: {e}");
        }
    }

    #[test]
    fn rows_split_round_robin_and_appending_keeps_the_split() {
        let shards = [Shard { index: 0, count: 3 }, Shard { index: 1, count: 3 }, Shard { index: 2, count: 3 }];
        for r in 0..100 {
            assert_eq!(shards.iter().filter(|s| s.owns(r)).count(), 1, "row {r}");
        }
        assert!(shards[1].owns(4) && shards[2].owns(5) && shards[0].owns(99));
    }
}
