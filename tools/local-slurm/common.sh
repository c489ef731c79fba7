# Shared settings and helpers of tools/local-slurm/{start,stop,test} (sourced, not run).
#
# Everything the local cluster writes lives in one state folder, $MBESREG_SLURM_STATE
# (default /tmp/mbesreg-slurm): configuration, munge key and socket, MariaDB data, SLURM
# state and spool, logs and pid files. Nothing is written to /etc, /run or /var: the SLURM
# commands find the configuration through SLURM_CONF (`. $MBESREG_SLURM_STATE/env`).

STATE="${MBESREG_SLURM_STATE:-/tmp/mbesreg-slurm}"
# ports on 127.0.0.1; SLURM's defaults, MariaDB one above its default
CTLD_PORT="${MBESREG_SLURM_CTLD_PORT:-6817}"
SLURMD_PORT="${MBESREG_SLURM_SLURMD_PORT:-6818}"
DBD_PORT="${MBESREG_SLURM_DBD_PORT:-6819}"
DB_PORT="${MBESREG_SLURM_DB_PORT:-3307}"
# seconds that start waits for the whole cluster (node idle, sacct answering)
START_TIMEOUT="${MBESREG_SLURM_START_TIMEOUT:-120}"

CLUSTER=mbesreg
ACCOUNT=mbesreg
PARTITION=debug
MARKER="$STATE/.mbesreg-local-slurm"
CONF="$STATE/etc/slurm.conf"
MUNGE_SOCKET="$STATE/munge/munge.socket"
DB_SOCKET="$STATE/mysql/run/mysqld.sock"

# Start order; stop goes the other way. name:process-name:pid-file
DAEMONS=(
  "munged:munged:$STATE/munge/munged.pid"
  "mariadb:mariadbd:$STATE/mysql/run/mysqld.pid"
  "slurmdbd:slurmdbd:$STATE/run/slurmdbd.pid"
  "slurmctld:slurmctld:$STATE/run/slurmctld.pid"
  "slurmd:slurmd:$STATE/run/slurmd.pid"
)

# Debian packages (and a command or file that proves each one is there)
PACKAGES="munge slurm-wlm slurmdbd slurm-wlm-mysql-plugin mariadb-server"
APT_LINE="apt-get install -y --no-install-recommends $PACKAGES"

say() { printf 'local-slurm: %s\n' "$*"; }
die() { printf 'local-slurm: error: %s\n' "$*" >&2; exit 1; }

need_root() {
  [ "$(id -u)" = 0 ] || die "must run as root (it starts munged, MariaDB and the SLURM daemons and runs jobs as root): sudo $0"
}

# Prints the packages of $PACKAGES that are missing (by the files they ship).
missing_packages() {
  local missing=""
  command -v munged >/dev/null 2>&1 && command -v unmunge >/dev/null 2>&1 || missing="$missing munge"
  for c in slurmctld slurmd sinfo sbatch sacct scontrol; do
    command -v "$c" >/dev/null 2>&1 || { missing="$missing slurm-wlm"; break; }
  done
  command -v slurmdbd >/dev/null 2>&1 && command -v sacctmgr >/dev/null 2>&1 || missing="$missing slurmdbd"
  compgen -G "/usr/lib/*/slurm-wlm/accounting_storage_mysql.so" >/dev/null \
    || compgen -G "/usr/lib*/slurm/accounting_storage_mysql.so" >/dev/null \
    || missing="$missing slurm-wlm-mysql-plugin"
  for c in mariadbd mariadb-install-db mariadb mariadb-admin; do
    command -v "$c" >/dev/null 2>&1 || { missing="$missing mariadb-server"; break; }
  done
  echo "$missing"
}

# pid of a daemon if its pid file names a live process of the expected name, else empty
live_pid() {
  local comm="$1" pidfile="$2" pid
  [ -s "$pidfile" ] || return 0
  pid="$(tr -dc '0-9' <"$pidfile")"
  [ -n "$pid" ] && [ -r "/proc/$pid/comm" ] || return 0
  [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$comm" ] && echo "$pid"
  return 0
}

# 0 when something listens on TCP port $1 (IPv4 or IPv6, any address)
port_in_use() {
  local hex
  hex="$(printf '%04X' "$1")"
  awk -v p=":$hex" 'NR > 1 && $4 == "0A" && substr($2, length($2) - 4) == p { found = 1 }
                    END { exit !found }' /proc/net/tcp /proc/net/tcp6 2>/dev/null
}

# The process listening on a port, where ss can tell
port_owner() {
  command -v ss >/dev/null 2>&1 || return 0
  ss -Hltnp "sport = :$1" 2>/dev/null | sed -n 's/.*users:((\("[^"]*"\),pid=\([0-9]*\).*/\1 (pid \2)/p' | head -1
}

slurm_env() {
  export SLURM_CONF="$CONF"
}
