//! `dronedar-server`: serve a DroneDAR model over gRPC, or probe one.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use dronedar_server::{Config, Listeners, ServerError};
use dronedar_server::{ExecutionProvider, LogFormat};

#[derive(Parser, Debug)]
#[command(version, about = "DroneDAR ranging service")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve the model (the default).
    Serve(ServeArgs),
    /// Ask a running server's health service; exit 0 when SERVING. For
    /// container health checks: no extra tools needed in the image.
    Health {
        /// Server address.
        #[arg(long, default_value = "http://127.0.0.1:50051")]
        addr: String,
        /// Service to ask about ("" = the whole server).
        #[arg(long, default_value = "")]
        service: String,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 3)]
        timeout_s: u64,
    },
}

/// Flags override the config file and the environment.
#[derive(Args, Debug, Default)]
struct ServeArgs {
    /// TOML config file (keys as in docs/OPERATIONS.md).
    #[arg(long, env = "DRONEDAR_CONFIG")]
    config: Option<PathBuf>,
    /// Model file (model.path).
    #[arg(long)]
    model: Option<PathBuf>,
    /// gRPC listen address (server.listen).
    #[arg(long)]
    listen: Option<String>,
    /// Metrics listen address, "" to disable (server.metrics_listen).
    #[arg(long)]
    metrics_listen: Option<String>,
    /// cpu, cuda or auto (model.execution_provider).
    #[arg(long, value_parser = parse_provider)]
    execution_provider: Option<ExecutionProvider>,
    /// human or json (log.format).
    #[arg(long, value_parser = parse_log_format)]
    log_format: Option<LogFormat>,
}

fn parse_provider(s: &str) -> Result<ExecutionProvider, String> {
    match s {
        "cpu" => Ok(ExecutionProvider::Cpu),
        "cuda" => Ok(ExecutionProvider::Cuda),
        "auto" => Ok(ExecutionProvider::Auto),
        _ => Err(format!("expected cpu, cuda or auto, got {s:?}")),
    }
}

fn parse_log_format(s: &str) -> Result<LogFormat, String> {
    match s {
        "human" => Ok(LogFormat::Human),
        "json" => Ok(LogFormat::Json),
        _ => Err(format!("expected human or json, got {s:?}")),
    }
}

fn load_config(args: ServeArgs) -> Result<Config, ServerError> {
    let mut c = Config::load(args.config.as_deref())?;
    if let Some(m) = args.model {
        c.model.path = m;
    }
    if let Some(l) = args.listen {
        c.server.listen = l;
    }
    if let Some(l) = args.metrics_listen {
        c.server.metrics_listen = l;
    }
    if let Some(p) = args.execution_provider {
        c.model.execution_provider = p;
    }
    if let Some(f) = args.log_format {
        c.log.format = f;
    }
    // The standard OTEL_EXPORTER_OTLP_ENDPOINT and OTEL_SERVICE_NAME fill
    // the [telemetry] keys left empty.
    c.telemetry = c.telemetry.with_env(|k| std::env::var(k).ok());
    c.validate()?;
    Ok(c)
}

fn init_logging(c: &Config, traces: Option<dronedar_server::telemetry::BoxedLayer>) {
    use tracing_subscriber::Layer;
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_new(&c.log.filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colour only on a terminal: escape codes in a redirected log (a file,
    // journald, a container's log driver) are noise to whoever reads it.
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let logs: dronedar_server::telemetry::BoxedLayer = match c.log.format {
        LogFormat::Json => fmt.json().with_filter(filter).boxed(),
        LogFormat::Human => fmt.with_filter(filter).boxed(),
    };
    // The log filter is the log layer's own: spans go to the trace layer
    // whatever the log level.
    tracing_subscriber::registry()
        .with(std::iter::once(logs).chain(traces).collect::<Vec<_>>())
        .init();
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
}

async fn serve(args: ServeArgs) -> Result<(), ServerError> {
    let config = load_config(args)?;
    let (telemetry, traces) = dronedar_server::telemetry::start(&config.telemetry)?.unzip();
    init_logging(&config, traces);
    let listeners = Listeners::bind(&config).await?;
    tracing::info!(
        grpc = %config.server.listen,
        metrics = %config.server.metrics_listen,
        model = %config.model.path.display(),
        otlp = %config.telemetry.otlp_endpoint,
        "starting"
    );
    let result = dronedar_server::run(config, listeners, shutdown_signal()).await;
    if let Some(t) = telemetry {
        // The last spans go out (bounded: a dead collector cannot hold the exit).
        let flush = tokio::task::spawn_blocking(move || t.shutdown(TRACE_FLUSH_TIMEOUT));
        let _ = flush.await;
    }
    result
}

/// Longest the exit waits for the last spans to be exported.
const TRACE_FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

async fn health(addr: String, service: String, timeout_s: u64) -> Result<(), String> {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let probe = async {
        let channel = tonic::transport::Endpoint::from_shared(addr.clone())
            .map_err(|e| format!("bad address {addr:?}: {e}"))?
            .connect()
            .await
            .map_err(|e| format!("cannot connect to {addr}: {e}"))?;
        let status = HealthClient::new(channel)
            .check(HealthCheckRequest { service })
            .await
            .map_err(|e| format!("health check failed: {}", e.message()))?
            .into_inner()
            .status();
        match status {
            tonic_health::pb::health_check_response::ServingStatus::Serving => Ok(()),
            other => Err(format!("not serving: {}", other.as_str_name())),
        }
    };
    tokio::time::timeout(std::time::Duration::from_secs(timeout_s), probe)
        .await
        .map_err(|_| format!("no answer from {addr} within {timeout_s} s"))?
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("dronedar-server: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match cli.command {
        Some(Command::Health {
            addr,
            service,
            timeout_s,
        }) => match runtime.block_on(health(addr, service, timeout_s)) {
            Ok(()) => {
                println!("SERVING");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("dronedar-server health: {e}");
                ExitCode::FAILURE
            }
        },
        Some(Command::Serve(args)) => serve_then_exit(runtime, args),
        None => serve_then_exit(runtime, cli.serve),
    }
}

/// Dropping a runtime waits for every blocking task, and a decode or model
/// run cannot be interrupted: one still in flight when the drain bound
/// passed would hold the exit past the orchestrator's grace period. `run`
/// has already waited as long as the drain allows, so nothing more is
/// waited for here.
fn serve_then_exit(runtime: tokio::runtime::Runtime, args: ServeArgs) -> ExitCode {
    let code = finish(runtime.block_on(serve(args)));
    runtime.shutdown_background();
    code
}

fn finish(r: Result<(), ServerError>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dronedar-server: {e}");
            ExitCode::FAILURE
        }
    }
}
