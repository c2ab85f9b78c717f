//! The game server: accepts TCP connections and gives each its own game session, so one
//! misbehaving client never affects another; stops cleanly when told to.

use crate::connection::Connection;
use crate::error::ProtocolError;
use crate::session::{GameSession, SessionLimits, StageCatalog};
use rally_proto::game::ErrorCode;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The default address: loopback, so a game server is never reachable from other machines
/// unless its operator asks for it.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:7001";

/// How a server runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    pub listen: SocketAddr,
    /// Stage for clients whose Hello leaves the stage empty; loaded at start.
    pub default_stage: String,
    /// Whether a Hello may name a stage file on the server's disk.
    pub allow_stage_files: bool,
    /// Connections served at once; one more is refused with SERVER_BUSY.
    pub max_connections: usize,
    /// A client that sends no complete message for this long is closed with TIMEOUT.
    pub idle_timeout: Duration,
    pub limits: SessionLimits,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            listen: DEFAULT_LISTEN.parse().expect("a valid literal address"),
            default_stage: rally_sim::Stage::TRAINING[0].to_string(),
            allow_stage_files: false,
            // Two actor workers of 6 games each (the actors' default), with room to reconnect.
            max_connections: 16,
            idle_timeout: Duration::from_secs(60),
            limits: SessionLimits::default(),
        }
    }
}

/// Why a server could not start or keep running.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("the default stage cannot be loaded: {0}")]
    Stage(#[from] rally_sim::StageError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot start the server's runtime: {0}")]
    Runtime(std::io::Error),
    #[error("the server thread panicked")]
    Panicked,
}

/// A bound server, ready to [`run`](Server::run).
pub struct Server {
    listener: TcpListener,
    catalog: Arc<StageCatalog>,
    config: ServerConfig,
}

impl Server {
    /// Loads the default stage and binds the listening socket.
    pub async fn bind(config: ServerConfig) -> Result<Self, ServerError> {
        let catalog = Arc::new(StageCatalog::new(
            &config.default_stage,
            config.allow_stage_files,
        )?);
        let listener =
            TcpListener::bind(config.listen)
                .await
                .map_err(|source| ServerError::Bind {
                    addr: config.listen,
                    source,
                })?;
        Ok(Self {
            listener,
            catalog,
            config,
        })
    }

    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().unwrap_or(self.config.listen)
    }

    /// Serves until `shutdown` completes, then tells every client SHUTTING_DOWN and waits for
    /// their connections to close.
    pub async fn run(self, shutdown: impl Future<Output = ()>) {
        let addr = self.local_addr();
        tracing::info!(
            %addr,
            stage = %self.catalog.default_stage().name(),
            max_connections = self.config.max_connections,
            "game server listening"
        );
        let stopping = CancellationToken::new();
        let connections = TaskTracker::new();
        let slots = Arc::new(Semaphore::new(self.config.max_connections));
        tokio::pin!(shutdown);
        loop {
            let accepted = tokio::select! {
                _ = &mut shutdown => break,
                accepted = self.listener.accept() => accepted,
            };
            let (stream, peer) = match accepted {
                Ok(accepted) => accepted,
                Err(err) => {
                    // Usually out of file descriptors: wait for connections to close.
                    tracing::warn!("accept failed: {err}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            let Ok(slot) = Arc::clone(&slots).try_acquire_owned() else {
                tracing::warn!(%peer, "refused: already serving {} connections", self.config.max_connections);
                let busy = ProtocolError::new(
                    ErrorCode::ServerBusy,
                    format!(
                        "this server already serves {} connections; try again later",
                        self.config.max_connections
                    ),
                );
                let connection = Connection::new(stream, peer, self.config.idle_timeout);
                connections.spawn(async move { connection.refuse(&busy).await });
                continue;
            };
            tracing::info!(%peer, "client connected");
            let session = GameSession::new(Arc::clone(&self.catalog), self.config.limits.clone());
            match spawn_session_thread(
                stream,
                peer,
                session,
                self.config.idle_timeout,
                stopping.clone(),
            ) {
                Ok(finished) => {
                    connections.spawn(async move {
                        // Dropped sender: the thread is done, however it ended.
                        let _ = finished.await;
                        drop(slot);
                    });
                }
                Err(err) => tracing::error!(%peer, "cannot start a session thread: {err}"),
            }
        }
        tracing::info!(%addr, "game server stopping");
        drop(self.listener);
        stopping.cancel();
        connections.close();
        connections.wait().await;
        tracing::info!(%addr, "game server stopped");
    }
}

/// Serves one connection on a thread of its own, with its own current-thread runtime: the
/// game step (CPU work, ~0.1 ms) then runs inline without stalling other connections, and an
/// answer costs one thread wake-up on the server instead of a hop to a blocking pool and back.
/// The returned receiver completes when the thread ends.
fn spawn_session_thread(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    session: GameSession,
    idle_timeout: Duration,
    stopping: CancellationToken,
) -> std::io::Result<tokio::sync::oneshot::Receiver<()>> {
    // The socket moves to the new thread's runtime; a std socket is the way across.
    let stream = stream.into_std()?;
    let (finished, on_finished) = tokio::sync::oneshot::channel::<()>();
    std::thread::Builder::new()
        .name(format!("game-session-{}", peer.port()))
        .spawn(move || {
            let _finished = finished;
            let runtime = match tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                Ok(runtime) => runtime,
                Err(err) => {
                    tracing::error!(%peer, "cannot start a session runtime: {err}");
                    return;
                }
            };
            runtime.block_on(async move {
                match tokio::net::TcpStream::from_std(stream) {
                    Ok(stream) => {
                        Connection::new(stream, peer, idle_timeout)
                            .serve(session, stopping)
                            .await
                    }
                    Err(err) => tracing::error!(%peer, "cannot adopt the connection: {err}"),
                }
            });
        })?;
    Ok(on_finished)
}

/// Runs a server on the current thread until Ctrl-C or SIGTERM: what `rally game` does.
pub fn serve_until_signal(config: ServerConfig) -> Result<(), ServerError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ServerError::Runtime)?;
    runtime.block_on(async {
        let server = Server::bind(config).await?;
        server.run(shutdown_signal()).await;
        Ok(())
    })
}

/// Completes on Ctrl-C or, on Unix, SIGTERM (what `docker stop` and systemd send).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(err) = tokio::signal::ctrl_c().await {
            tracing::warn!("cannot listen for Ctrl-C: {err}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut terminate) => {
                terminate.recv().await;
            }
            Err(err) => {
                tracing::warn!("cannot listen for SIGTERM: {err}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C received"),
        _ = terminate => tracing::info!("SIGTERM received"),
    }
}

/// A server running on its own thread and runtime: for tests, benchmarks and for embedding
/// game servers in another program. Dropping it stops the server.
pub struct ServerHandle {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ServerHandle {
    /// Binds and starts serving before returning, so clients may connect at once.
    pub fn spawn(config: ServerConfig) -> Result<Self, ServerError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(ServerError::Runtime)?;
        let server = runtime.block_on(Server::bind(config))?;
        let addr = server.local_addr();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name(format!("game-server-{}", addr.port()))
            .spawn(move || {
                runtime.block_on(server.run(async {
                    // A dropped sender also means stop.
                    let _ = stopped.await;
                }));
            })
            .map_err(ServerError::Runtime)?;
        Ok(Self {
            addr,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops the server and waits until every connection is closed.
    pub fn shutdown(mut self) -> Result<(), ServerError> {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> Result<(), ServerError> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| ServerError::Panicked),
            None => Ok(()),
        }
    }
}

impl Drop for ServerHandle {
    fn drop(&mut self) {
        let _ = self.stop_and_join();
    }
}
