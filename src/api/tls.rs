//! TLS for both transports (rustls with the ring provider): the `tls_cert` / `tls_key` PEM
//! files serve gRPC (tonic's own acceptor) and REST ([`TlsListener`], an axum listener whose
//! handshakes run beside the accept loop, so a slow client cannot hold up the others);
//! `tls_client_ca` makes client certificates signed by that CA mandatory (mutual TLS).

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// A client that has not finished its handshake by then is dropped.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// The server's TLS settings, read and checked once at start.
#[derive(Clone)]
pub struct Tls {
    cert_pem: Vec<u8>,
    key_pem: Vec<u8>,
    client_ca_pem: Option<Vec<u8>>,
    rest: TlsAcceptor,
}

impl Tls {
    /// Reads the PEM files; an error names the file and what is wrong with it.
    pub fn load(cert: &Path, key: &Path, client_ca: Option<&Path>) -> anyhow::Result<Tls> {
        let provider = ring_provider();
        // The process default too, for tonic's acceptor (a second install is a no-op error).
        let _ = provider.as_ref().clone().install_default();
        let read = |setting: &str, path: &Path| {
            std::fs::read(path).with_context(|| format!("{setting} {}", path.display()))
        };
        let cert_pem = read("tls_cert", cert)?;
        let key_pem = read("tls_key", key)?;
        let client_ca_pem = client_ca.map(|p| read("tls_client_ca", p)).transpose()?;
        let certs = certificates("tls_cert", cert, &cert_pem)?;
        let private_key = PrivateKeyDer::from_pem_slice(&key_pem).with_context(|| {
            format!(
                "tls_key {}: no PEM private key (PKCS#8, PKCS#1 or SEC1)",
                key.display()
            )
        })?;
        let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()
            .context("the ring provider supports no TLS version")?;
        let builder = match (&client_ca_pem, client_ca) {
            (Some(pem), Some(path)) => {
                let mut roots = rustls::RootCertStore::empty();
                for c in certificates("tls_client_ca", path, pem)? {
                    roots
                        .add(c)
                        .with_context(|| format!("tls_client_ca {}", path.display()))?;
                }
                let verifier = rustls::server::WebPkiClientVerifier::builder_with_provider(
                    Arc::new(roots),
                    provider.clone(),
                )
                .build()
                .with_context(|| format!("tls_client_ca {}", path.display()))?;
                builder.with_client_cert_verifier(verifier)
            }
            _ => builder.with_no_client_auth(),
        };
        let mut config = builder
            .with_single_cert(certs, private_key)
            .with_context(|| {
                format!(
                    "tls_cert {} and tls_key {} do not form a usable pair",
                    cert.display(),
                    key.display()
                )
            })?;
        config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        Ok(Tls {
            cert_pem,
            key_pem,
            client_ca_pem,
            rest: TlsAcceptor::from(Arc::new(config)),
        })
    }

    /// The same identity (and client CA) for tonic's acceptor.
    pub fn grpc(&self) -> tonic::transport::ServerTlsConfig {
        let identity = tonic::transport::Identity::from_pem(&self.cert_pem, &self.key_pem);
        let config = tonic::transport::ServerTlsConfig::new()
            .identity(identity)
            .timeout(HANDSHAKE_TIMEOUT);
        match &self.client_ca_pem {
            Some(ca) => config.client_ca_root(tonic::transport::Certificate::from_pem(ca)),
            None => config,
        }
    }

    pub fn mutual(&self) -> bool {
        self.client_ca_pem.is_some()
    }

    /// The REST listener over `tcp`.
    pub fn listener(&self, tcp: TcpListener) -> std::io::Result<TlsListener> {
        TlsListener::new(tcp, self.rest.clone())
    }
}

/// rustls' ring provider (tonic's `tls-ring`). rustls 0.23.48 deprecates it in favour of
/// aws-lc-rs, whose post-quantum key exchange needs the aws-lc C build (cmake, minutes on two
/// cores); ring's classical suites (TLS 1.2/1.3, X25519, P-256/P-384) are what we ship.
#[allow(deprecated)]
fn ring_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn certificates(
    setting: &str,
    path: &Path,
    pem: &[u8],
) -> anyhow::Result<Vec<CertificateDer<'static>>> {
    let certs = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("{setting} {}: malformed PEM", path.display()))?;
    if certs.is_empty() {
        bail!("{setting} {}: no PEM certificate in it", path.display());
    }
    Ok(certs)
}

/// Accepted TCP connections whose TLS handshake has completed, for `axum::serve`.
pub struct TlsListener {
    established: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
    accepting: tokio::task::JoinHandle<()>,
}

impl TlsListener {
    fn new(tcp: TcpListener, acceptor: TlsAcceptor) -> std::io::Result<TlsListener> {
        let local = tcp.local_addr()?;
        let (tx, established) = mpsc::channel(64);
        let accepting = tokio::spawn(async move {
            loop {
                let (stream, peer) = match tcp.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        // Out of descriptors and the like: wait instead of spinning.
                        tracing::warn!(error = %e, "REST accept failed");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let _ = stream.set_nodelay(true);
                let (acceptor, tx) = (acceptor.clone(), tx.clone());
                tokio::spawn(async move {
                    match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(stream)).await {
                        Ok(Ok(tls)) => {
                            let _ = tx.send((tls, peer)).await;
                        }
                        Ok(Err(e)) => tracing::debug!(%peer, error = %e, "TLS handshake failed"),
                        Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                    }
                });
            }
        });
        Ok(TlsListener {
            established,
            local,
            accepting,
        })
    }
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        self.accepting.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.established.recv().await {
            Some(connection) => connection,
            // The accept loop only ends when the listener is dropped.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local)
    }
}
