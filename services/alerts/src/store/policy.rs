//! The life-cycle policy: which webhook receiver hears of what, and which diver states end
//! which alerts.

use super::records::WebhookEvent;
use crate::config::ReceiverKind;
use diverwatch_proto::{AlertKind, DiverStateKind};

/// Whether a receiver of `kind` gets `event` for an alert that is (already) `resolved`.
/// Alertmanager has no acknowledgement; PagerDuty ignores an acknowledge after the resolve, so it
/// is not sent then. Generic receivers get everything.
pub fn receiver_wants(kind: ReceiverKind, event: WebhookEvent, resolved: bool) -> bool {
    match (kind, event) {
        (ReceiverKind::Generic, _) => true,
        (ReceiverKind::Alertmanager, WebhookEvent::Acknowledge) => false,
        (ReceiverKind::Pagerduty, WebhookEvent::Acknowledge) => !resolved,
        _ => true,
    }
}

/// Whether a diver in state `state` shows that the condition of an alert of `kind` is over.
pub fn state_ends(kind: AlertKind, state: DiverStateKind) -> bool {
    match kind {
        AlertKind::Stopped | AlertKind::NeverSwimming => state == DiverStateKind::Swimming,
        AlertKind::Lost => state != DiverStateKind::Lost,
        AlertKind::PipelineStale => !matches!(state, DiverStateKind::Stale | DiverStateKind::Lost),
    }
}
