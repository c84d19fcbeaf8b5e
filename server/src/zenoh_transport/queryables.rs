//! The zenoh door's queryables: `<prefix>/sessions` (the list) and, per session,
//! `<prefix>/sessions/*/<leaf>` for every [`SessionQuery`]. Each answer is a `proto` type;
//! each refusal an [`ErrorBody`] in an error reply, with the same code HTTP gives for the
//! same fault. A query about a session another service serves is left to it: the querier
//! gets one answer, from the owner ([`super::speaks_for`]); the list is each service's own,
//! for the querier to merge.

use std::sync::Arc;

use proto::keys::{self, SessionQuery};
use proto::{ErrorBody, ErrorCode};
use serde::Serialize;
use zenoh::query::Query;

use crate::engine::Engine;
use crate::error::ServiceError;
use crate::frames::MAX_FRAME_BYTES;
use crate::goal_image;
use crate::payload;

async fn reply<T: Serialize>(query: &Query, outcome: Result<T, ServiceError>) {
    let body = outcome.map(|body| serde_json::to_vec(&body));
    let sent = match body {
        Ok(Ok(bytes)) => query.reply(query.key_expr().clone(), bytes).await,
        Ok(Err(e)) => reply_err(query, ErrorBody::new(ErrorCode::Internal, e.to_string())).await,
        Err(e) => reply_err(query, ErrorBody { error: e.detail() }).await,
    };
    if let Err(e) = sent {
        tracing::warn!(key = %query.key_expr(), error = %e, "query reply not sent");
    }
}

async fn reply_err(query: &Query, body: ErrorBody) -> zenoh::Result<()> {
    // An ErrorBody always serialises; the fallback is never sent.
    query
        .reply_err(serde_json::to_vec(&body).unwrap_or_default())
        .await
}

/// The query's payload, when it has a non-empty one; refused, before it is copied, when it
/// is over [`payload::MAX_ZENOH_PAYLOAD`].
/// A set-point may be a goal image, held to the frame limit; what it holds to if it is JSON
/// is checked after.
fn payload_of(query: &Query, what: SessionQuery) -> Result<Option<Vec<u8>>, ServiceError> {
    let Some(p) = query.payload() else {
        return Ok(None);
    };
    let max = match what {
        SessionQuery::Setpoint => MAX_FRAME_BYTES,
        _ => payload::MAX_ZENOH_PAYLOAD,
    };
    if p.len() > max {
        return Err(ServiceError::TooLarge { size: p.len(), max });
    }
    Ok(Some(p.to_bytes().into_owned()).filter(|p| !p.is_empty()))
}

/// Answers one query about session `id`.
async fn answer(engine: &Arc<Engine>, id: &str, what: SessionQuery, query: &Query) {
    let payload = match payload_of(query, what) {
        Ok(payload) => payload,
        Err(e) => return reply::<()>(query, Err(e)).await,
    };
    match what {
        SessionQuery::State => reply(query, engine.info(id)).await,
        SessionQuery::Config => match payload {
            None => reply(query, engine.info(id)).await,
            Some(bytes) => {
                let outcome = payload::decode(&bytes)
                    .and_then(|c| engine.configure(id, c))
                    .map(|(info, _created)| info);
                reply(query, outcome).await
            }
        },
        SessionQuery::History => {
            let asked = match payload {
                None => Ok(proto::HistoryQuery::default()),
                Some(bytes) => payload::decode::<proto::HistoryQuery>(&bytes),
            };
            let history = asked.and_then(|q| {
                let steps = engine.history(id, q.last.unwrap_or(usize::MAX))?;
                Ok(proto::History {
                    session: id.to_string(),
                    steps,
                })
            });
            reply(query, history).await
        }
        SessionQuery::Delete => {
            let outcome = engine.delete(id).map(|()| proto::Deleted {
                deleted: id.to_string(),
            });
            reply(query, outcome).await
        }
        SessionQuery::Reset => {
            let outcome = engine.reset(id).map(|()| proto::Reset {
                reset: id.to_string(),
            });
            reply(query, outcome).await
        }
        SessionQuery::Setpoint => {
            // No payload reads as an empty body does over HTTP: not JSON.
            let bytes = payload.unwrap_or_default();
            let outcome = if goal_image::is_goal_image(&bytes) {
                goal_image::teach_payload(engine, id, bytes.into()).await
            } else {
                goal_image::set_json(engine, id, &bytes)
            };
            let outcome = outcome.map(|points| proto::SetpointAccepted {
                setpoint: id.to_string(),
                points,
            });
            reply(query, outcome).await
        }
    }
}

/// Declares every queryable, each served by a task of its own.
pub(super) async fn declare(
    session: &zenoh::Session,
    engine: &Arc<Engine>,
    prefix: &str,
) -> zenoh::Result<Vec<tokio::task::JoinHandle<()>>> {
    let mut tasks = Vec::new();
    for what in SessionQuery::ALL {
        let queryable = session
            .declare_queryable(keys::any_session(prefix, what.leaf()))
            .await?;
        let (engine, prefix) = (engine.clone(), prefix.to_string());
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                match keys::session_of(&prefix, query.key_expr().as_str()) {
                    Some(id) if !super::speaks_for(&engine, id) => {}
                    Some(id) => answer(&engine, id, what, &query).await,
                    // One refusal for the network, not one per service.
                    None if engine
                        .cluster()
                        .is_some_and(|c| !c.places_here(query.key_expr().as_str())) => {}
                    None => {
                        let refusal = ServiceError::InvalidId(query.key_expr().to_string());
                        reply(&query, Err::<(), _>(refusal)).await
                    }
                }
            }
        }));
    }
    let list = session.declare_queryable(keys::sessions(prefix)).await?;
    let engine = engine.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(query) = list.recv_async().await {
            let body = proto::SessionList {
                sessions: engine.list(),
            };
            reply(&query, Ok::<_, ServiceError>(body)).await;
        }
    }));
    Ok(tasks)
}
