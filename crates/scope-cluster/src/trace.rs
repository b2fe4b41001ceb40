//! Worker spans in the run's trace: a work item carries the W3C `traceparent` of the
//! coordinator's span of the run (`cluster_run`), and the worker's `work_item` span takes it as
//! its OpenTelemetry parent, so with OTLP export on (`telemetry.otlp_endpoint`, in both
//! processes) the episode's spans on the worker — run, episode, subtask, step, actor handlers,
//! `vlm.call` — land in the run's trace. Without an OpenTelemetry layer there is no context to
//! pass and nothing is sent.

use opentelemetry::trace::{
    SpanContext, SpanId, TraceContextExt as _, TraceFlags, TraceId, TraceState,
};
use tracing_opentelemetry::OpenTelemetrySpanExt as _;

/// The `traceparent` of `span` (`00-<32 hex trace id>-<16 hex span id>-<2 hex flags>`);
/// `None` when it has no valid OpenTelemetry context (no OTLP layer installed).
pub fn traceparent(span: &tracing::Span) -> Option<String> {
    let cx = span.context();
    let sc = cx.span().span_context().clone();
    sc.is_valid().then(|| {
        format!(
            "00-{:032x}-{:016x}-{:02x}",
            sc.trace_id(),
            sc.span_id(),
            sc.trace_flags().to_u8()
        )
    })
}

/// The remote span a `traceparent` names; `None` for a malformed or invalid one.
pub fn parse_traceparent(traceparent: &str) -> Option<SpanContext> {
    let mut parts = traceparent.trim().split('-');
    let (v, t, s, f) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    if v != "00" || parts.next().is_some() || t.len() != 32 || s.len() != 16 || f.len() != 2 {
        return None;
    }
    let sc = SpanContext::new(
        TraceId::from_hex(t).ok()?,
        SpanId::from_hex(s).ok()?,
        TraceFlags::new(u8::from_str_radix(f, 16).ok()?),
        true,
        TraceState::default(),
    );
    sc.is_valid().then_some(sc)
}

/// Makes `span` (not yet entered) a child of the remote span `traceparent` names; `false` when
/// it is malformed (the span then starts its own trace).
pub fn adopt(span: &tracing::Span, traceparent: &str) -> bool {
    match parse_traceparent(traceparent) {
        Some(sc) => span
            .set_parent(opentelemetry::Context::new().with_remote_span_context(sc))
            .is_ok(),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opentelemetry::trace::TracerProvider as _;
    use tracing_subscriber::layer::SubscriberExt as _;

    #[test]
    fn a_span_adopted_from_a_traceparent_is_in_its_trace() {
        let provider = opentelemetry_sdk::trace::SdkTracerProvider::builder().build();
        let layer = tracing_opentelemetry::layer().with_tracer(provider.tracer("test"));
        let subscriber = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(subscriber, || {
            let run = tracing::info_span!("cluster_run");
            let tp = traceparent(&run).expect("a context under the OpenTelemetry layer");
            let run_sc = run.context().span().span_context().clone();
            let item = tracing::info_span!(parent: None, "work_item");
            assert!(adopt(&item, &tp));
            let sc = item.context().span().span_context().clone();
            assert_eq!(sc.trace_id(), run_sc.trace_id(), "one trace");
            assert_ne!(sc.span_id(), run_sc.span_id());
            // A span without a parent starts a trace of its own.
            let other = tracing::info_span!(parent: None, "other");
            assert_ne!(
                other.context().span().span_context().trace_id(),
                run_sc.trace_id()
            );
        });
    }

    #[test]
    fn traceparents_round_trip_and_malformed_ones_are_refused() {
        let tp = "00-0af7651916cd43dd8448eb211c80319c-b7ad6b7169203331-01";
        let sc = parse_traceparent(tp).unwrap();
        assert!(sc.is_remote() && sc.is_sampled());
        for bad in [
            "",
            "01-0af7651916cd43dd8448eb211c80319c-b7ad6b7169203331-01",
            "00-0af7651916cd43dd8448eb211c80319c-b7ad6b7169203331",
            "00-00000000000000000000000000000000-b7ad6b7169203331-01",
            "00-0af7651916cd43dd8448eb211c80319c-b7ad6b71692033zz-01",
            "00-0af7651916cd43dd8448eb211c80319c-b7ad6b7169203331-01-x",
        ] {
            assert!(parse_traceparent(bad).is_none(), "{bad}");
        }
        // No OpenTelemetry layer: no context to pass.
        assert!(traceparent(&tracing::info_span!("x")).is_none());
    }
}
