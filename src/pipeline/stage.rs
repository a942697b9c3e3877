//! The stages of a run, each named once: its key in the report
//! (`stage_seconds`, `stage_peak_rss_bytes`, `cache.skipped_stages`) and
//! its label (progress bars, and the stage the memory budget's message
//! names).

/// One stage of a run, in the order a run goes through them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    /// The solid's narrow-band level set, and Ω from it.
    Distance,
    /// Ω's Betti numbers and OpenVDB's mesh of it.
    DomainTopology,
    /// Closest points and the MA rule's marked voxels, per 64³ tile.
    MedialAxis,
    /// Homotopic thinning of the marked voxels.
    Thinning,
    /// The four stages above read from the stage cache instead.
    CacheLoad,
    /// Every γ's kernel search, repairs and checks.
    Zones,
    /// Writing the family's files (and the cache's records of them).
    Write,
}

impl Stage {
    /// Every stage, in run order.
    pub const ALL: [Stage; 7] = [Stage::Distance, Stage::DomainTopology, Stage::MedialAxis, Stage::Thinning, Stage::CacheLoad, Stage::Zones, Stage::Write];

    /// The stages a cache hit skips ([`Stage::CacheLoad`] stands for them).
    pub const SHARED: [Stage; 4] = [Stage::Distance, Stage::DomainTopology, Stage::MedialAxis, Stage::Thinning];

    /// The stage's key in the report.
    pub const fn key(self) -> &'static str {
        match self {
            Stage::Distance => "distance",
            Stage::DomainTopology => "domain_topology",
            Stage::MedialAxis => "medial_axis",
            Stage::Thinning => "thinning",
            Stage::CacheLoad => "cache_load",
            Stage::Zones => "zones",
            Stage::Write => "write",
        }
    }

    /// The stage's label in progress bars and messages.
    pub const fn label(self) -> &'static str {
        match self {
            Stage::Distance => "distance",
            Stage::DomainTopology => "domain topology",
            Stage::MedialAxis => "medial axis",
            Stage::Thinning => "thinning",
            Stage::CacheLoad => "cache load",
            Stage::Zones => "zones",
            Stage::Write => "writing",
        }
    }

    /// Names this stage as the one running now ([`crate::memory::set_stage`]).
    pub fn enter(self) {
        crate::memory::set_stage(self.label());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_labels_are_distinct() {
        let keys: std::collections::BTreeSet<_> = Stage::ALL.iter().map(|s| s.key()).collect();
        let labels: std::collections::BTreeSet<_> = Stage::ALL.iter().map(|s| s.label()).collect();
        assert_eq!((keys.len(), labels.len()), (Stage::ALL.len(), Stage::ALL.len()));
    }
}
