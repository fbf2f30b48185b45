#!/usr/bin/env bash
# Test/lab credentials for a secured run: a CA, the router's TLS certificate,
# and a password file per identity (user) the ACL (acl.json5) knows.
#
#   deploy/security/make_pki.sh [--users "USER ..."] DIR [NAME_OR_IP ...]
#
# NAME_OR_IP: every name and address clients use to reach the router (they
# are checked against the certificate). Default: router localhost 127.0.0.1
# (router is its name inside deploy/compose.secure.yaml).
# USER: the identities, separated by spaces, commas or newlines (--users, or the
# environment variable MTST_PKI_USERS). Default: the hover fleet's (9 UAVs, two
# tracker processes), as deploy/security/make_acl.py makes the ACL for it:
#   world launcher gcs netem observer uav1 ... uav9 trackers-1_2_3_4_5 trackers-6_7_8_9
# For another fleet: --users "$(python deploy/security/make_acl.py N --users)".
# Writes into DIR:
#   ca.pem ca.key               the CA (keep ca.key off the hosts)
#   router.pem router.key       the router's certificate and key
#   users.txt                   the router's dictionary: user:password lines
#   USER.password               each user's password (one per process: give each host only its own)
# A real deployment uses its own CA and passwords; these are random, for labs and tests.
set -euo pipefail
default_users="world launcher gcs netem observer uav1 uav2 uav3 uav4 uav5 uav6 uav7 uav8 uav9 trackers-1_2_3_4_5 trackers-6_7_8_9"
users=${MTST_PKI_USERS:-$default_users}
if [ "${1:-}" = "--users" ]; then
  users=${2:?make_pki.sh: --users needs a list of user names}
  shift 2
fi
dir=${1:?usage: make_pki.sh [--users "USER ..."] DIR [NAME_OR_IP ...]}
shift || true
users=$(printf '%s' "$users" | tr ',\n' '  ')
[ -n "${users// /}" ] || { echo "make_pki.sh: no users given" >&2; exit 2; }
for user in $users; do
  [[ $user =~ ^[A-Za-z0-9_-]+$ ]] || { echo "make_pki.sh: user name '$user': letters, digits, '_' and '-' only" >&2; exit 2; }
done
[ $# -gt 0 ] || set -- router localhost 127.0.0.1
command -v openssl >/dev/null || { echo "make_pki.sh: openssl is required (apt-get install -y openssl)" >&2; exit 2; }
mkdir -p "$dir"
cd "$dir"
umask 077

san=""
for n in "$@"; do
  if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then san+="IP:$n,"; else san+="DNS:$n,"; fi
done
san=${san%,}

openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=cf-uavs-mtst CA" \
  -keyout ca.key -out ca.pem 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=$1" -keyout router.key -out router.csr 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' \
  "$san" > router.ext
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 365 \
  -extfile router.ext -out router.pem 2>/dev/null
rm -f router.csr router.ext ca.srl

: > users.txt
for user in $users; do
  pw=$(openssl rand -hex 16)
  printf '%s\n' "$pw" > "$user.password"
  printf '%s:%s\n' "$user" "$pw" >> users.txt
done
# Certificates are public; the container user must be able to read the rest too.
chmod 644 ca.pem router.pem
chmod 640 router.key users.txt ./*.password
echo "make_pki.sh: wrote $(pwd): ca.pem router.pem router.key users.txt and USER.password for" $users "(SAN $san)"
